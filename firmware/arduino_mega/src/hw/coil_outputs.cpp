#include "hw/coil_outputs.h"

void coil_outputs_init()
{
    /* 8-bit timers: fast PWM mode 3 (TOP 0xFF), no prescaler */
    TCCR0A = _BV(WGM01) | _BV(WGM00);
    TCCR0B = _BV(CS00);
    TCCR2A = _BV(WGM21) | _BV(WGM20);
    TCCR2B = _BV(CS20);
    /* 16-bit timers: fast PWM mode 14 (TOP = ICRn), no prescaler */
    TCCR1A = _BV(WGM11);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS10);
    ICR1 = PWM_TOP;
    TCCR3A = _BV(WGM31);
    TCCR3B = _BV(WGM33) | _BV(WGM32) | _BV(CS30);
    ICR3 = PWM_TOP;
    TCCR4A = _BV(WGM41);
    TCCR4B = _BV(WGM43) | _BV(WGM42) | _BV(CS40);
    ICR4 = PWM_TOP;

#define X(i, right, left, en_right, en_left) \
    COIL_OUTPUT_WRITE(right, left, false, 0);\
    pin_write(right, false);                 \
    pin_write(left, false);                  \
    pin_make_output(right);                  \
    pin_make_output(left);                   \
    pwm_connect(right);                      \
    pwm_connect(left);                       \
    pin_write(en_right, false);              \
    pin_write(en_left, false);               \
    pin_make_output(en_right);               \
    pin_make_output(en_left);
    COIL_PINS(X)
#undef X
}

void PinEnables::set(uint8_t driven_mask)
{
#define X(i, right, left, en_right, en_left)       \
    pin_write(en_right, (driven_mask >> i) & 1u);  \
    pin_write(en_left, (driven_mask >> i) & 1u);
    COIL_PINS(X)
#undef X
}
