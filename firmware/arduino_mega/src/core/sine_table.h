/* |sin| and |cos| over half a period (512 of the period's 1024 steps; both
   repeat every half period) as unsigned bytes, 128 = 1.0 (the resolution of
   the old signed Q7 table), computed by the compiler (C++14 constexpr), so no
   generated file and no start-up cost. Magnitudes, not signed values: the
   8-bit PWM takes a magnitude and a direction, the AVR's fractional multiply
   takes two bytes, and the signs of sin and cos follow from the quadrant of
   the phase alone. The cos table follows the sin table, so one pointer plus
   512 reaches it. The tables live in RAM (1 KB of the Mega's 8 KB, as the
   Q7 table did), read with plain loads, so the core needs no AVR flash
   accessors. */
#ifndef CELLBOT_SINE_TABLE_H
#define CELLBOT_SINE_TABLE_H

#include <stdint.h>

#define SINE_TABLE_BITS 10 /* steps per period: 1024 */
#define SINE_TABLE_SIZE (1 << SINE_TABLE_BITS)
#define SINE_HALF_STEPS (SINE_TABLE_SIZE / 2)
#define SINE_MAGNITUDE_FULL 128 /* table value of |sin| = 1 */

struct SineMagnitudeTable {
    uint8_t sin_half[SINE_HALF_STEPS]; /* round(128 |sin(2 pi i / 1024)|) */
    uint8_t cos_half[SINE_HALF_STEPS]; /* round(128 |cos(2 pi i / 1024)|) */
};

extern const SineMagnitudeTable kSineMagnitude;

#endif
