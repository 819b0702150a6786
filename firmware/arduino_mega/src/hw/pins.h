/* Pin access by Arduino pin number, resolved at compile time: with a constant
   pin, each switch folds into the single register access it names. */
#ifndef CELLBOT_PINS_H
#define CELLBOT_PINS_H

#include <avr/io.h>
#include <stdint.h>

#include "config.h"
#include "hw/mega2560_pins.h"

#define CELLBOT_ALWAYS_INLINE static inline __attribute__((always_inline))

CELLBOT_ALWAYS_INLINE void pin_make_output(uint8_t pin)
{
    switch (pin) {
#define X(p, port, bit) \
    case p:             \
        DDR##port |= _BV(bit); \
        break;
        MEGA2560_DIGITAL_PINS(X)
#undef X
    }
}

CELLBOT_ALWAYS_INLINE void pin_write(uint8_t pin, bool high)
{
    switch (pin) {
#define X(p, port, bit)            \
    case p:                        \
        if (high)                  \
            PORT##port |= _BV(bit); \
        else                       \
            PORT##port &= (uint8_t)~_BV(bit); \
        break;
        MEGA2560_DIGITAL_PINS(X)
#undef X
    }
}

/* Connect the pin's compare output (non-inverting fast PWM). */
CELLBOT_ALWAYS_INLINE void pwm_connect(uint8_t pin)
{
    switch (pin) {
#define X(p, timer, ch, bits)                  \
    case p:                                    \
        TCCR##timer##A |= _BV(COM##timer##ch##1); \
        break;
        MEGA2560_PWM_PINS(X)
#undef X
    }
}

/* Write a compare register. For the 16-bit timers only the low byte is
   written: their TOP is 255, so every high byte this firmware writes is 0 and
   the timer's TEMP register (the high byte a low-byte write commits) stays 0.
   One store instead of two, twelve times per synthesis tick. */
static_assert(PWM_TOP <= 255, "low-byte compare writes need TOP <= 255");
#define PWM_WRITE_8(timer, ch, counts) OCR##timer##ch = (counts)
#define PWM_WRITE_16(timer, ch, counts) OCR##timer##ch##L = (counts)

CELLBOT_ALWAYS_INLINE void pwm_write(uint8_t pin, uint8_t counts)
{
    switch (pin) {
#define X(p, timer, ch, bits)                     \
    case p:                                       \
        PWM_WRITE_##bits(timer, ch, counts);      \
        break;
        MEGA2560_PWM_PINS(X)
#undef X
    }
}

/* 1 if the pin has a compare output, for compile-time checks of the pin map. */
constexpr bool pin_has_pwm(uint8_t pin)
{
    return false
#define X(p, timer, ch, bits) || pin == p
        MEGA2560_PWM_PINS(X)
#undef X
        ;
}

constexpr bool pin_on_timer(uint8_t pin, uint8_t timer_number)
{
    return false
#define X(p, timer, ch, bits) || (pin == p && timer_number == timer)
        MEGA2560_PWM_PINS(X)
#undef X
        ;
}

#endif
