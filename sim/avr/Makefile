# The simavr harness that runs the coil-driver firmware (see README.md).
# Built against the firmware's config.h and pin table, so it reads the same
# pin map the firmware drives.
FIRMWARE_SRC := ../../firmware/arduino_mega/src
BUILD := build
CFLAGS ?= -O2 -g -Wall -Wextra
CPPFLAGS += -I/usr/include/simavr -I$(FIRMWARE_SRC)
LDLIBS := -lsimavr -lpthread -lutil

.PHONY: all clean
all: $(BUILD)/cellbot-avr-harness

$(BUILD)/cellbot-avr-harness: harness.c $(FIRMWARE_SRC)/config.h $(FIRMWARE_SRC)/hw/mega2560_pins.h
	@mkdir -p $(BUILD)
	$(CC) $(CPPFLAGS) $(CFLAGS) $< -o $@ $(LDLIBS)

clean:
	rm -rf $(BUILD)
