#include "core/field_plan.h"

#include <math.h>
#include <string.h>

namespace {

const uint8_t kCoilAxis[COIL_COUNT] = {0, 0, 1, 1, 2, 2}; /* x x y y z z */

/* Coil i's coefficient (a duty in [-1, 1] per unit wave) into the plan:
   magnitude round(|duty| * pwm_top) within the limit, and its sign. */
void set_coefficient(CoilPlan &plan, uint8_t i, float duty, const PlanScale &scale)
{
    float counts = fabsf(duty) * scale.pwm_top;
    plan.magnitude[i] = counts >= scale.duty_limit ? (uint8_t)scale.duty_limit : (uint8_t)lroundf(counts);
    if (duty < 0.0f)
        plan.negative |= (uint8_t)(1u << i);
}

}  // namespace

uint32_t phase_increment(float frequency_hz, uint32_t rate_hz)
{
    /* frequency_hz = mantissa * 2^(exponent - 150) exactly, so
       frequency_hz * 2^32 = mantissa * 2^shift */
    uint32_t bits;
    memcpy(&bits, &frequency_hz, sizeof bits);
    uint8_t exponent = (uint8_t)(bits >> 23);
    uint64_t numerator = bits & 0x7FFFFFUL;
    int16_t shift = (int16_t)(exponent == 0 ? 1 : exponent) - 150 + 32; /* subnormals: no hidden bit */
    if (exponent != 0)
        numerator |= 0x800000UL;
    uint64_t denominator = rate_hz;
    if (shift >= 0)
        numerator <<= shift; /* < 2^49 in the documented range */
    else if (shift > -40)
        denominator <<= -shift;
    else
        return 0; /* below 2^-16 counts */
    /* round(n / d) with halves up = floor((2 n + d) / (2 d)) */
    return (uint32_t)((2 * numerator + denominator) / (2 * denominator));
}

void plan_rolling(const cb_set_config_t &config, const PlanScale &scale, float frequency_hz, float heading_rad,
                  float amplitude, CoilPlan &plan)
{
    plan.phase_increment = phase_increment(frequency_hz, scale.synthesis_rate_hz);
    const float axis_wave[3] = {config.chirality * cosf(heading_rad), config.chirality * sinf(heading_rad), 1.0f};
    plan.rolling = 1;
    plan.negative = 0;
    for (uint8_t i = 0; i < COIL_COUNT; ++i)
        set_coefficient(plan, i, config.coil_sign[i] * config.coil_gain[i] * amplitude * axis_wave[kCoilAxis[i]],
                        scale);
}

void plan_static(const cb_set_config_t &config, const PlanScale &scale, float bx, float by, float bz,
                 CoilPlan &plan)
{
    const float field[3] = {bx, by, bz};
    plan.phase_increment = 0; /* the phase waits where it is */
    plan.rolling = 0;
    plan.negative = 0;
    for (uint8_t i = 0; i < COIL_COUNT; ++i)
        set_coefficient(plan, i, config.coil_sign[i] * config.coil_gain[i] * field[kCoilAxis[i]], scale);
}

uint8_t plan_driven_coils(const CoilPlan &plan)
{
    uint8_t mask = 0;
    for (uint8_t i = 0; i < COIL_COUNT; ++i)
        if (plan.magnitude[i] != 0)
            mask |= (uint8_t)(1u << i);
    return mask;
}
