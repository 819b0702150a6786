#include "core/field_plan.h"

#include <math.h>

namespace {

const uint8_t kCoilAxis[COIL_COUNT] = {0, 0, 1, 1, 2, 2};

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
    plan.cos_mask = 0;
    for (uint8_t i = 0; i < COIL_COUNT; ++i) {
        uint8_t axis = kCoilAxis[i];
        float duty = config.coil_sign[i] * config.coil_gain[i] * amplitude * axis_wave[axis];
        /* wave_gain is in half counts: the interrupt takes the high word of gain * Q15 wave */
        plan.wave_gain[i] = clamp_round(duty * 2.0f * scale.pwm_top, (int16_t)(2 * scale.duty_limit));
        plan.offset[i] = 0;
        if (axis == 2)
            plan.cos_mask |= (uint8_t)(1u << i);
    }
}

void plan_static(const cb_set_config_t &config, const PlanScale &scale, float bx, float by, float bz,
                 CoilPlan &plan)
{
    const float field[3] = {bx, by, bz};
    plan.phase_increment = 0;
    plan.cos_mask = 0;
    for (uint8_t i = 0; i < COIL_COUNT; ++i) {
        float duty = config.coil_sign[i] * config.coil_gain[i] * field[kCoilAxis[i]];
        plan.wave_gain[i] = 0;
        plan.offset[i] = clamp_round(duty * scale.pwm_top, scale.duty_limit);
    }
}

uint8_t plan_driven_coils(const CoilPlan &plan)
{
    uint8_t mask = 0;
    for (uint8_t i = 0; i < COIL_COUNT; ++i)
        if (plan.wave_gain[i] != 0 || plan.offset[i] != 0)
            mask |= (uint8_t)(1u << i);
    return mask;
}
