/* The coil driver on the Arduino Mega 2560: wires the hardware-free core to
   the timers, the UART, the pins and the EEPROM, and runs the main loop.

   Interrupts: TIMER5_COMPA (synthesis, SYNTHESIS_RATE_HZ), USART0_RX (one
   byte into a ring buffer), USART0_UDRE (transmit). The main loop decodes,
   answers and plans, then sleeps until the next interrupt. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/delay.h>

#include "config.h"
#include "core/driver.h"
#include "core/synthesizer.h"
#include "hw/coil_outputs.h"
#include "hw/eeprom_storage.h"
#include "hw/uart.h"

static Synthesizer synthesizer(SYNTHESIS_TICKS_PER_MS);
static PinEnables enables;
static EepromStorage storage;
static Driver driver(synthesizer, enables, storage, uart_tx, true, true);

/* TCNT5 at the end of the last synthesis interrupt: its own duration in cycles
   (the timer counts CPU cycles from the compare match that raised it). */
static volatile uint16_t synthesis_end_count;

/* MCUSR survives in .noinit; after a watchdog reset the watchdog stays armed
   at its shortest timeout, so it is read and stopped before C++ start-up. */
static uint8_t reset_cause __attribute__((section(".noinit")));
/* Set just before a requested restart (RESET), so the watchdog reset that
   performs it is not reported as fault RESET; 32 bits, so that power-up
   garbage matches it by chance only once in 4 billion boots. */
static uint32_t restart_marker __attribute__((section(".noinit")));
static const uint32_t kRestartRequested = 0x52455354UL; /* "REST" */
extern "C" void read_reset_cause() __attribute__((naked, used, section(".init3")));
extern "C" void read_reset_cause()
{
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

extern "C" void __cxa_pure_virtual()
{
    for (;;) {
    }
}

static void synthesis_timer_init()
{
    /* Timer5, CTC mode 4 (TOP = OCR5A), no prescaler */
    static_assert(SYNTHESIS_TIMER_TOP < 65536UL, "synthesis rate too low for a 16-bit timer");
    OCR5A = SYNTHESIS_TIMER_TOP;
    TCCR5A = 0;
    TCCR5B = _BV(WGM52) | _BV(CS50);
    TIMSK5 = _BV(OCIE5A);
}

/* The coils' compare registers for one tick. */
static inline void write_coils(const CoilPlan &plan, const Synthesizer::Wave &wave) __attribute__((always_inline));
static inline void write_coils(const CoilPlan &plan, const Synthesizer::Wave &wave)
{
#define X(i, right, left, en_right, en_left)                             \
    COIL_OUTPUT_WRITE(right, left, Synthesizer::coil_negative(i, wave), \
                      Synthesizer::coil_magnitude(plan.magnitude[i], i, wave));
    COIL_PINS(X)
#undef X
}

/* Bytes only: the plan (main loop) holds every coil's magnitude and sign, so a
   tick is the phase step, one table pair and per coil one multiply and two
   compare-register writes. Each plan slot and mode has its own copy of the
   code, so every plan field is a load from a fixed address. */
ISR(TIMER5_COMPA_vect, __attribute__((optimize("O2"))))
{
    uint8_t mode = synthesizer.advance();
    if (mode == Synthesizer::kOff) {
#define X(i, right, left, en_right, en_left) COIL_OUTPUT_WRITE(right, left, false, 0);
        COIL_PINS(X)
#undef X
    } else if (mode & Synthesizer::kRollingBit) {
        if (mode & Synthesizer::kSlotBit)
            write_coils(synthesizer.plan(1), synthesizer.rolling_wave(synthesizer.plan(1)));
        else
            write_coils(synthesizer.plan(0), synthesizer.rolling_wave(synthesizer.plan(0)));
    } else {
        if (mode & Synthesizer::kSlotBit)
            write_coils(synthesizer.plan(1), Synthesizer::static_wave(synthesizer.plan(1)));
        else
            write_coils(synthesizer.plan(0), Synthesizer::static_wave(synthesizer.plan(0)));
    }
    synthesis_end_count = TCNT5;
}

/* RESET: let the ACK leave (the queue, then the last byte's 20 us in the
   shift register), then the shortest hardware watchdog restarts the MCU. */
static void restart_after_reply() __attribute__((noreturn));
static void restart_after_reply()
{
    while (!uart_tx.empty())
        uart_kick();
    _delay_us(100);
    restart_marker = kRestartRequested;
    cli();
    wdt_enable(WDTO_15MS);
    wdt_reset(); /* the new timeout counts from here */
    for (;;) {
    }
}

static uint16_t synthesis_isr_cycles()
{
    uint16_t count;
    cli();
    count = synthesis_end_count;
    sei();
    return (uint16_t)(count + SYNTHESIS_ISR_UNSEEN_CYCLES);
}

int main()
{
    coil_outputs_init();
    uart_init();
    synthesis_timer_init();
    bool requested = (reset_cause & _BV(WDRF)) && !(reset_cause & _BV(BORF)) && restart_marker == kRestartRequested;
    restart_marker = 0;
    driver.boot(!requested && (reset_cause & (_BV(WDRF) | _BV(BORF))));
    wdt_enable(HARDWARE_WATCHDOG_TIMEOUT);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
    for (;;) {
        wdt_reset();
        uint8_t byte;
        while (uart_rx.pop(byte))
            if (driver.receive(byte))
                uart_kick(); /* answer each frame at once, also while more bytes stream in */
        if (driver.restart_requested())
            restart_after_reply();
        driver.set_isr_cycles(synthesis_isr_cycles());
        driver.poll();
        uart_kick();
        /* sleep until the next interrupt, unless a byte slipped in since the check */
        cli();
        if (uart_rx.empty()) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
