/* Every compile-time setting of the coil driver in one place (GRBL style):
   rates, limits, defaults of the run-time configuration, and the pin map of
   the lab's H-bridge board. Plain C macros, so the firmware, its host tests and
   the simavr harness (sim/avr) all read the same values. */
#ifndef CELLBOT_CONFIG_H
#define CELLBOT_CONFIG_H

/* ---- identity ----------------------------------------------------------- */
#define FIRMWARE_VERSION_MAJOR 0
#define FIRMWARE_VERSION_MINOR 1
#define FIRMWARE_VERSION_PATCH 0
#define RIG_ID 0UL

/* ---- clock, synthesis, serial -------------------------------------------- */
#define CPU_HZ 16000000UL
/* The synthesis interrupt (Timer5, CTC mode 4) computes the field and writes
   every coil's PWM at this fixed rate. A multiple of 1000 so uptime and the
   command watchdog count whole milliseconds in ticks. */
#ifndef SYNTHESIS_RATE_HZ /* a build may set it (make SYNTHESIS_RATE_HZ=8000UL), e.g. to measure */
#define SYNTHESIS_RATE_HZ 8000UL
#endif
#define SYNTHESIS_TICKS_PER_MS (SYNTHESIS_RATE_HZ / 1000UL)
#define SYNTHESIS_TIMER_TOP (CPU_HZ / SYNTHESIS_RATE_HZ - 1UL)
/* Cycles of the synthesis interrupt after its last TCNT5 read (register pops
   and RETI) plus the vector jump before its first instruction; added to the
   self-measured ISR time that STATUS.isr_load_permille reports. Measured
   against simavr's cycle count (sim/avr_benchmarks.py): 13 registers popped. */
#define SYNTHESIS_ISR_UNSEEN_CYCLES 53U
/* SPEC baud rate: exact at 16 MHz with U2X (UBRR = 16e6 / (8 * 500000) - 1 = 3). */
#define UART_BAUD 500000UL
#define UART_UBRR (CPU_HZ / (8UL * UART_BAUD) - 1UL)
#define UART_RX_QUEUE_BYTES 256
#define UART_TX_QUEUE_BYTES 256

/* ---- PWM ---------------------------------------------------------------- */
/* Every PWM timer runs fast PWM without prescaler: Timer0/Timer2 (8-bit) in
   mode 3 (TOP 0xFF), Timer1/3/4 (16-bit) in mode 14 with ICRn = PWM_TOP, the
   modes simavr models. The lab's pin map puts D4, D9 and D10 on the 8-bit
   timers, so TOP is 255 everywhere: one carrier of 16 MHz / 256 = 62.5 kHz
   (>= 20 kHz, inaudible) and 8-bit duty resolution on every channel. */
#define PWM_TOP 255
#define PWM_CARRIER_HZ (CPU_HZ / (PWM_TOP + 1UL))

/* ---- hard limits (whatever the command or configuration says) ------------ */
/* Largest |duty| any coil input gets, as a fraction of PWM_TOP. */
#define LIMIT_COIL_DUTY_MAX 1.0f
#define LIMIT_COIL_DUTY_COUNTS ((int)(LIMIT_COIL_DUTY_MAX * PWM_TOP + 0.5f))

/* ---- defaults of the run-time configuration (SET_CONFIG / EEPROM) -------- */
/* Defined once, in protocol/messages.toml [default_config], and generated into
   protocol_messages.h (the host's emulator and vectors use the same source).
   Coils in protocol order +X -X +Y -Y +Z -Z. */
#define DEFAULT_COIL_GAIN CB_DEFAULT_COIL_GAIN
#define DEFAULT_COIL_SIGN CB_DEFAULT_COIL_SIGN
#define DEFAULT_F_MAX_HZ CB_DEFAULT_F_MAX_HZ
#define DEFAULT_AMPLITUDE_MAX CB_DEFAULT_AMPLITUDE_MAX
#define DEFAULT_WATCHDOG_TIMEOUT_MS CB_DEFAULT_WATCHDOG_TIMEOUT_MS
#define DEFAULT_TELEMETRY_PERIOD_MS CB_DEFAULT_TELEMETRY_PERIOD_MS
#define DEFAULT_CHIRALITY CB_DEFAULT_CHIRALITY

/* EEPROM address of the configuration record (magic, version, payload, CRC). */
#define CONFIG_EEPROM_ADDRESS 0

/* AVR hardware watchdog: resets the MCU if the main loop stops (wdt_enable code). */
#define HARDWARE_WATCHDOG_TIMEOUT WDTO_250MS

/* ---- pin map (Arduino Mega numbering) ------------------------------------- */
/* The lab's board: one H-bridge per coil with two PWM inputs ("right" drives
   positive duty, "left" negative) and two enable lines, high while the coil is
   driven. From rig.md: +Y 2/3 26/27, +X 4/5 24/25, -Y 6/7 22/23,
   -X 8/9 32/33, +Z 10/11 30/31, -Z 12/13 28/29. D13 is driven by OC1C. */
#define COIL_PX_PWM_RIGHT 4
#define COIL_PX_PWM_LEFT 5
#define COIL_PX_EN_RIGHT 24
#define COIL_PX_EN_LEFT 25

#define COIL_NX_PWM_RIGHT 8
#define COIL_NX_PWM_LEFT 9
#define COIL_NX_EN_RIGHT 32
#define COIL_NX_EN_LEFT 33

#define COIL_PY_PWM_RIGHT 2
#define COIL_PY_PWM_LEFT 3
#define COIL_PY_EN_RIGHT 26
#define COIL_PY_EN_LEFT 27

#define COIL_NY_PWM_RIGHT 6
#define COIL_NY_PWM_LEFT 7
#define COIL_NY_EN_RIGHT 22
#define COIL_NY_EN_LEFT 23

#define COIL_PZ_PWM_RIGHT 10
#define COIL_PZ_PWM_LEFT 11
#define COIL_PZ_EN_RIGHT 30
#define COIL_PZ_EN_LEFT 31

#define COIL_NZ_PWM_RIGHT 12
#define COIL_NZ_PWM_LEFT 13
#define COIL_NZ_EN_RIGHT 28
#define COIL_NZ_EN_LEFT 29

/* X-macro over the coils in protocol order: X(index, pwm_right, pwm_left, en_right, en_left). */
#define COIL_PINS(X)                                                                  \
    X(0, COIL_PX_PWM_RIGHT, COIL_PX_PWM_LEFT, COIL_PX_EN_RIGHT, COIL_PX_EN_LEFT)      \
    X(1, COIL_NX_PWM_RIGHT, COIL_NX_PWM_LEFT, COIL_NX_EN_RIGHT, COIL_NX_EN_LEFT)      \
    X(2, COIL_PY_PWM_RIGHT, COIL_PY_PWM_LEFT, COIL_PY_EN_RIGHT, COIL_PY_EN_LEFT)      \
    X(3, COIL_NY_PWM_RIGHT, COIL_NY_PWM_LEFT, COIL_NY_EN_RIGHT, COIL_NY_EN_LEFT)      \
    X(4, COIL_PZ_PWM_RIGHT, COIL_PZ_PWM_LEFT, COIL_PZ_EN_RIGHT, COIL_PZ_EN_LEFT)      \
    X(5, COIL_NZ_PWM_RIGHT, COIL_NZ_PWM_LEFT, COIL_NZ_EN_RIGHT, COIL_NZ_EN_LEFT)

#endif /* CELLBOT_CONFIG_H */
