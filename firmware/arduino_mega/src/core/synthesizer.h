/* Direct digital synthesis of the coil duties, shared between the main loop
   (which plans) and the synthesis interrupt (which ticks).

   Every tick the 32-bit phase accumulator advances by the plan's increment,
   phase = 2^32 * f / R per second, so a command change (a new plan) never
   resets it: the rotation stays phase-continuous. Each coil follows one wave
   (sin or cos of the phase) times a gain, plus an offset for static fields:
   three axis waveforms reduced to six signed PWM counts.

   Plans are double-buffered: the loop writes the draft slot, then publishes
   it with one byte store; the interrupt only reads the published slot. The
   command watchdog lives here too, so the field goes off in the very tick the
   deadline passes, independent of what the main loop is doing. */
#ifndef CELLBOT_SYNTHESIZER_H
#define CELLBOT_SYNTHESIZER_H

#include <stdint.h>

#include "core/barrier.h"
#include "core/sine_table.h"

#define COIL_COUNT 6

struct CoilPlan {
    uint32_t phase_increment;
    int16_t wave_gain[COIL_COUNT]; /* half PWM counts per unit of the coil's wave */
    int16_t offset[COIL_COUNT];    /* PWM counts added after the wave */
    uint8_t cos_mask;              /* bit i: coil i follows cos(phase), else sin(phase) */
};

class Synthesizer {
public:
    Synthesizer(uint8_t ticks_per_ms, int16_t duty_limit_counts)
        : ticks_per_ms_(ticks_per_ms), duty_limit_(duty_limit_counts), active_(kOff), draft_(0),
          deadline_slot_(0), trips_(0), ms_sub_(0), ticks_(0), uptime_ms_(0), phase_(0)
    {
        deadline_[0] = deadline_[1] = 0;
    }

    /* ---- main loop side ---- */

    /* The slot the interrupt is not reading; fill it, then publish(). */
    CoilPlan &draft()
    {
        draft_ = (active_ == 0) ? 1 : 0;
        return plans_[draft_];
    }

    /* Start synthesising the draft; the field goes off at `deadline_tick`
       unless fed again. */
    void publish(uint32_t deadline_tick)
    {
        feed(deadline_tick);
        CELLBOT_BARRIER();
        active_ = draft_;
    }

    void feed(uint32_t deadline_tick)
    {
        uint8_t slot = deadline_slot_ ^ 1;
        deadline_[slot] = deadline_tick;
        CELLBOT_BARRIER();
        deadline_slot_ = slot;
    }

    /* All coils to zero from the next tick on. */
    void switch_off() { active_ = kOff; }

    bool is_on() const { return active_ != kOff; }
    uint8_t trip_count() const { return trips_; }
    uint32_t ticks() const { return read_stable(ticks_); }
    uint32_t uptime_ms() const { return read_stable(uptime_ms_); }
    uint32_t phase() const { return read_stable(phase_); }

    /* ---- interrupt side: one synthesis period ---- */
    inline void tick(int16_t counts[COIL_COUNT]) __attribute__((always_inline))
    {
        uint32_t now = ticks_ + 1;
        ticks_ = now;
        if (++ms_sub_ == ticks_per_ms_) {
            ms_sub_ = 0;
            uptime_ms_ = uptime_ms_ + 1;
        }
        uint8_t slot = active_;
        if (slot != kOff && (int32_t)(now - deadline_[deadline_slot_]) >= 0) {
            active_ = slot = kOff;
            trips_ = trips_ + 1;
        }
        if (slot == kOff) {
            for (uint8_t i = 0; i < COIL_COUNT; ++i)
                counts[i] = 0;
            return;
        }
        const CoilPlan &plan = plans_[slot];
        uint32_t phase = phase_ + plan.phase_increment;
        phase_ = phase;
        /* nearest of 1024 table steps: round the top 16 phase bits to 10 */
        uint16_t index = (uint16_t)(((uint16_t)(phase >> 16) + (1u << 5)) >> 6);
        int16_t s = kSineTable.q15[index & (SINE_TABLE_SIZE - 1)];
        int16_t c = kSineTable.q15[(index + SINE_TABLE_SIZE / 4) & (SINE_TABLE_SIZE - 1)];
        uint8_t mask = plan.cos_mask;
        for (uint8_t i = 0; i < COIL_COUNT; ++i, mask >>= 1) {
            int16_t wave = (mask & 1) ? c : s;
            int16_t v = (int16_t)((((int32_t)plan.wave_gain[i] * wave) + 0x8000L) >> 16) + plan.offset[i];
            if (v > duty_limit_)
                v = duty_limit_;
            else if (v < -duty_limit_)
                v = (int16_t)-duty_limit_;
            counts[i] = v;
        }
    }

    static const uint8_t kOff = 2;

private:
    static uint32_t read_stable(const volatile uint32_t &value)
    {
        /* the interrupt may change a 32-bit value between byte loads: read until two reads agree */
        uint32_t a, b;
        do {
            a = value;
            b = value;
        } while (a != b);
        return a;
    }

    const uint8_t ticks_per_ms_;
    const int16_t duty_limit_;
    CoilPlan plans_[2];
    volatile uint8_t active_; /* 0 or 1: the published plan; kOff: all coils zero */
    uint8_t draft_;
    volatile uint32_t deadline_[2];
    volatile uint8_t deadline_slot_;
    volatile uint8_t trips_;
    uint8_t ms_sub_;
    volatile uint32_t ticks_;
    volatile uint32_t uptime_ms_;
    volatile uint32_t phase_;
};

#endif
