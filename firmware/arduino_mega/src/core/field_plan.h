/* From a field command and the configuration to a synthesis plan: the field
   model of SPEC.md (rolling B = A (chirality sin(phi) d + cos(phi) z),
   d = (cos heading, sin heading, 0), or a static B), the per-coil mapping
   duty[i] = coil_sign[i] * coil_gain[i] * B[axis(i)] for +X -X +Y -Y +Z -Z,
   and the duty limit. Main loop only, once per command: every coil's
   coefficient (its duty at the wave's peak) in float, rounded once to PWM
   counts; the phase increment exactly in integers. The interrupt gets bytes. */
#ifndef CELLBOT_FIELD_PLAN_H
#define CELLBOT_FIELD_PLAN_H

#include <stdint.h>

#include "core/synthesizer.h"
#include "protocol_messages.h"

struct PlanScale {
    uint32_t synthesis_rate_hz;
    int16_t pwm_top;        /* PWM counts of duty 1.0 */
    int16_t duty_limit;     /* largest |counts| any coil gets (<= 255) */
};

/* SPEC 7.3's round(frequency_hz * 2^32 / rate_hz) mod 2^32, exact (halves
   round up), for finite 0 <= frequency_hz < 65536. */
uint32_t phase_increment(float frequency_hz, uint32_t rate_hz);

/* Caller has checked the command against the protocol and config limits. */
void plan_rolling(const cb_set_config_t &config, const PlanScale &scale, float frequency_hz, float heading_rad,
                  float amplitude, CoilPlan &plan);
void plan_static(const cb_set_config_t &config, const PlanScale &scale, float bx, float by, float bz,
                 CoilPlan &plan);

/* Bit i set when coil i is driven by the plan (its enables go high). */
uint8_t plan_driven_coils(const CoilPlan &plan);

#endif
