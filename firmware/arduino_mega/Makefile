# CI build of the coil driver with Debian's avr-gcc (the lab flashes with
# PlatformIO, platformio.ini, over the same sources), and the host unit tests
# of the hardware-free core with g++.
#
#   make          build/cellbot.elf + .hex, prints flash and RAM use
#   make test     g++ unit tests of src/core against protocol/vectors
#   make clean

MCU := atmega2560
BUILD := build
ELF := $(BUILD)/cellbot.elf
PYTHON ?= python3
VECTORS := ../../protocol/vectors/vectors.json

CORE_SRC := $(wildcard src/core/*.cpp)
HW_SRC := $(wildcard src/hw/*.cpp)
HEADERS := $(wildcard src/*.h src/core/*.h src/hw/*.h)
TEST_SRC := $(wildcard test/*.cpp)

AVR_CXX := avr-g++
# `make SYNTHESIS_RATE_HZ=8000UL BUILD=build-8k` builds another rate (config.h's default otherwise)
RATE_FLAG := $(if $(SYNTHESIS_RATE_HZ),-DSYNTHESIS_RATE_HZ=$(SYNTHESIS_RATE_HZ))
# Link-time optimisation as PlatformIO's atmelavr platform builds it, so that this ELF is the one
# the lab flashes (`make pio` checks the two agree in size).
AVR_FLAGS := -mmcu=$(MCU) -DF_CPU=16000000UL $(RATE_FLAG) -Os -std=gnu++14 -Wall -Wextra -Werror \
	-fno-exceptions -fno-rtti -fno-threadsafe-statics -ffunction-sections -fdata-sections -flto -Isrc
AVR_LDFLAGS := -mmcu=$(MCU) -Os -Wl,--gc-sections -flto -fuse-linker-plugin

HOST_CXX ?= g++
HOST_FLAGS := -O2 -g -std=c++14 -Wall -Wextra -Werror -Isrc -I$(BUILD)/test

AVR_OBJ := $(patsubst src/%.cpp,$(BUILD)/avr/%.o,$(CORE_SRC) $(HW_SRC))

.PHONY: all test clean size

all: $(ELF) $(BUILD)/cellbot.hex size

$(BUILD)/avr/%.o: src/%.cpp $(HEADERS)
	@mkdir -p $(dir $@)
	$(AVR_CXX) $(AVR_FLAGS) -c $< -o $@

$(ELF): $(AVR_OBJ)
	$(AVR_CXX) $(AVR_LDFLAGS) $^ -o $@

$(BUILD)/cellbot.hex: $(ELF)
	avr-objcopy -O ihex -R .eeprom $< $@

# Flash = .text + .data (initial values live in flash); RAM = .data + .bss + .noinit.
size: $(ELF)
	@avr-size -A $(ELF) | awk '\
	  $$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} $$1==".noinit"{n=$$2} \
	  END{printf "cellbot.elf: flash %d B of 262144 (%.1f %%), RAM %d B of 8192 (%.1f %%, static; stack not included)\n", \
	      t+d, 100*(t+d)/262144, d+b+n, 100*(d+b+n)/8192}'

$(BUILD)/test/vectors.inc: $(VECTORS) test/vectors_to_c.py
	@mkdir -p $(dir $@)
	$(PYTHON) test/vectors_to_c.py $(VECTORS) $@

$(BUILD)/test/core_tests: $(CORE_SRC) $(TEST_SRC) $(HEADERS) $(wildcard test/*.h) $(BUILD)/test/vectors.inc
	$(HOST_CXX) $(HOST_FLAGS) $(CORE_SRC) $(TEST_SRC) -o $@ -lm

test: $(BUILD)/test/core_tests
	$(BUILD)/test/core_tests

clean:
	rm -rf $(BUILD)

# The lab's PlatformIO build, exercised offline (CI has no PlatformIO registry): validate
# platformio.ini with `pio project config`, build [env:ci] (ci/platform: the avr-gcc on PATH,
# SCons from the Python environment as ci/tool-scons) and check that its flash and RAM are
# within 1 % of this Makefile's ELF. tests/firmware runs the simavr tests on both ELFs.
PIO ?= pio
PIO_CORE := $(abspath $(BUILD)/pio-core)
PIO_ELF := $(BUILD)/pio/ci/firmware.elf
PIO_ENV := PLATFORMIO_CORE_DIR=$(PIO_CORE) PLATFORMIO_BUILD_DIR=$(abspath $(BUILD)/pio) \
	PLATFORMIO_SETTING_ENABLE_TELEMETRY=no PLATFORMIO_SETTING_CHECK_PLATFORMIO_INTERVAL=3650
SIZES = avr-size -A $(1) | awk '$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} $$1==".noinit"{n=$$2} \
	END{print t+d, d+b+n}'

.PHONY: pio
pio: $(ELF)
	@mkdir -p $(PIO_CORE)/packages && rm -rf $(PIO_CORE)/packages/tool-scons && cp -r ci/tool-scons $(PIO_CORE)/packages/
	$(PIO_ENV) $(PIO) project config > /dev/null
	$(PIO_ENV) $(PIO) run -e ci
	@set -- $$($(call SIZES,$(ELF))) $$($(call SIZES,$(PIO_ELF))); \
	echo "flash: make $$1 B, pio $$3 B; RAM: make $$2 B, pio $$4 B"; \
	awk -v a=$$1 -v b=$$3 -v c=$$2 -v d=$$4 'BEGIN{if ((a-b)^2 > (a/100)^2 || (c-d)^2 > (c/100)^2) \
	  {print "the pio ELF differs from the Makefile ELF by more than 1 %"; exit 1}}'
