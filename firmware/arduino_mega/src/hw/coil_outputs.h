/* The H-bridge inputs of the six coils: PWM timers, duty writes from the
   synthesis interrupt, and the enable lines (pin map in config.h). */
#ifndef CELLBOT_COIL_OUTPUTS_H
#define CELLBOT_COIL_OUTPUTS_H

#include <stdint.h>

#include "config.h"
#include "core/driver.h"
#include "core/synthesizer.h"
#include "hw/pins.h"

#define X(i, right, left, en_right, en_left)                                                         \
    static_assert(pin_has_pwm(right) && pin_has_pwm(left), "coil " #i ": PWM pins need a compare output"); \
    static_assert(!pin_on_timer(right, 5) && !pin_on_timer(left, 5), "coil " #i ": Timer5 is the synthesis timer");
COIL_PINS(X)
#undef X
static_assert(PWM_TOP == 255, "the 8-bit timers (D4, D9, D10) fix TOP at 255");

/* Timers 0-4 in fast PWM at PWM_TOP, compare outputs of the coil pins connected, duties 0. */
void coil_outputs_init();

/* PWM counts of one coil and its direction: positive on the "right" input,
   negative on "left"; the other input 0, written first, so the two are never
   both on. */
#define COIL_OUTPUT_WRITE(right, left, negative, counts) \
    do {                                                 \
        uint8_t coil_counts = (counts);                  \
        if (negative) {                                  \
            pwm_write(right, 0);                         \
            pwm_write(left, coil_counts);                \
        } else {                                         \
            pwm_write(left, 0);                          \
            pwm_write(right, coil_counts);               \
        }                                                \
    } while (0)

class PinEnables : public CoilEnables {
public:
    void set(uint8_t driven_mask) override;
};

#endif
