#include "core/field_plan.h"

#include <math.h>

namespace {

const uint8_t kCoilAxis[COIL_COUNT] = {0, 0, 1, 1, 2, 2}; /* x x y y z z */

int16_t clamp_round(float value, int16_t limit)
{
    if (value > limit)
        return limit;
    if (value < -limit)
        return (int16_t)-limit;
    return (int16_t)lroundf(value);
}

}  // namespace

void plan_rolling(const cb_set_config_t &config, const PlanScale &scale, float frequency_hz, float heading_rad,
                  float amplitude, CoilPlan &plan)
{
    /* round(f * 2^32 / R) */
    plan.phase_increment = (uint32_t)(frequency_hz * (4294967296.0f / (float)scale.synthesis_rate_hz) + 0.5f);
    const float axis_wave[3] = {config.chirality * cosf(heading_rad), config.chirality * sinf(heading_rad), 1.0f};
    plan.rolling = 1;
    for (uint8_t i = 0; i < COIL_COUNT; ++i) {
        float duty = config.coil_sign[i] * config.coil_gain[i] * amplitude * axis_wave[kCoilAxis[i]];
        /* the interrupt computes gain * wave_q7 / 128 and the wave peaks at 127 */
        plan.gain[i] = clamp_round(duty * scale.pwm_top * (128.0f / 127.0f),
                                   Synthesizer::rolling_gain_limit(scale.duty_limit));
    }
}

void plan_static(const cb_set_config_t &config, const PlanScale &scale, float bx, float by, float bz,
                 CoilPlan &plan)
{
    const float field[3] = {bx, by, bz};
    plan.phase_increment = 0; /* the phase waits where it is */
    plan.rolling = 0;
    for (uint8_t i = 0; i < COIL_COUNT; ++i) {
        float duty = config.coil_sign[i] * config.coil_gain[i] * field[kCoilAxis[i]];
        plan.gain[i] = clamp_round(duty * scale.pwm_top, scale.duty_limit);
    }
}

uint8_t plan_driven_coils(const CoilPlan &plan)
{
    uint8_t mask = 0;
    for (uint8_t i = 0; i < COIL_COUNT; ++i)
        if (plan.gain[i] != 0)
            mask |= (uint8_t)(1u << i);
    return mask;
}
