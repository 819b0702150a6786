/* Direct digital synthesis of the coil duties, shared between the main loop
   (which plans) and the synthesis interrupt (which ticks).

   Every tick the 32-bit phase accumulator advances by the plan's increment,
   round(2^32 f / R), so a command change (a new plan) never resets it: the
   rotation stays phase-continuous. In a rolling plan coil i follows
   gain[i] * sin(phase) (x and y coils) or gain[i] * cos(phase) (z coils),
   the wave in Q7 and the gain in PWM counts * 128/127 (so the wave's peak
   gives the full count); in a static plan gain[i] is the coil's constant PWM
   count. The planner bounds every gain (rolling_gain_limit), and
   |gain * wave| <= |gain| * 127/128, so no tick can exceed the limit.

   Plans are double-buffered: the loop writes the draft slot, then publishes
   it with one byte store; the interrupt only reads the published slot. The
   command watchdog counts down here too, so the field goes off in the very
   tick the timeout ends, whatever the main loop is doing. */
#ifndef CELLBOT_SYNTHESIZER_H
#define CELLBOT_SYNTHESIZER_H

#include <stdint.h>

#include "config.h"
#include "core/barrier.h"
#include "core/sine_table.h"

#define COIL_COUNT 6

struct CoilPlan {
    uint32_t phase_increment;
    uint8_t rolling;            /* 1: gain times the coil's wave; 0: static counts */
    int16_t gain[COIL_COUNT];   /* rolling: PWM counts * 128/127 at wave peak; static: PWM counts */
};

/* Coils +X -X +Y -Y follow sin(phase), +Z -Z cos(phase) (SPEC.md's rolling field). */
constexpr bool coil_follows_cos(uint8_t coil) { return coil >= 4; }

class Synthesizer {
public:
    explicit Synthesizer(uint8_t ticks_per_ms)
        : ticks_per_ms_(ticks_per_ms), active_(kOff), draft_(0), feed_slot_(0), feed_seq_(0), seen_feed_(0),
          remaining_(0), trips_(0), ticks_(0), phase_(0)
    {
        feed_ticks_[0] = feed_ticks_[1] = 0;
    }

    /* ---- main loop side ---- */

    /* The slot the interrupt is not reading; fill it, then publish(). */
    CoilPlan &draft()
    {
        draft_ = (active_ == 0) ? 1 : 0;
        return plans_[draft_];
    }

    /* Largest |gain| of a rolling plan whose ticks stay within `limit_counts`. */
    static constexpr int16_t rolling_gain_limit(int16_t limit_counts) { return (int16_t)(limit_counts * 128 / 127); }

    /* Synthesise the draft from the next tick on; the field goes off after
       `ticks_left` ticks unless fed again. */
    void publish(uint16_t ticks_left)
    {
        feed(ticks_left);
        CELLBOT_BARRIER();
        active_ = draft_;
    }

    /* Restart the watchdog countdown at `ticks_left` (>= 1) from the next tick. */
    void feed(uint16_t ticks_left)
    {
        uint8_t slot = feed_slot_ ^ 1;
        feed_ticks_[slot] = ticks_left ? ticks_left : 1;
        CELLBOT_BARRIER();
        feed_slot_ = slot;
        CELLBOT_BARRIER();
        feed_seq_ = (uint8_t)(feed_seq_ + 1);
    }

    /* All coils to zero from the next tick on. */
    void switch_off() { active_ = kOff; }

    bool is_on() const { return active_ != kOff; }
    uint8_t trip_count() const { return trips_; }
    uint32_t ticks() const { return read_stable(ticks_); }
    uint32_t uptime_ms() const { return ticks() / ticks_per_ms_; }
    uint8_t ticks_per_ms() const { return ticks_per_ms_; }
    uint32_t phase() const { return read_stable(phase_); }

    /* ---- interrupt side: one synthesis period ---- */

    struct Wave {
        int8_t sin_q7, cos_q7;
    };

    /* Advance the clock, the watchdog and the phase by one tick. Returns the
       plan of this tick, or nullptr when the field is off (all coils 0). */
    inline const CoilPlan *advance(Wave &wave) __attribute__((always_inline))
    {
        ticks_ = ticks_ + 1;
        uint8_t feed = feed_seq_;
        if (feed != seen_feed_) {
            seen_feed_ = feed;
            remaining_ = feed_ticks_[feed_slot_];
        }
        uint8_t slot = active_;
        if (slot == kOff)
            return nullptr;
        if (--remaining_ == 0) {
            active_ = kOff;
            trips_ = (uint8_t)(trips_ + 1);
            return nullptr;
        }
        const CoilPlan *plan = &plans_[slot];
        uint32_t phase = phase_ + plan->phase_increment;
        phase_ = phase;
        /* nearest of 1024 table steps: the top 10 bits of phase + half a step,
           taken bytewise (a shift of a 32-bit value by 22 is a loop on the AVR) */
        static_assert(SINE_TABLE_BITS == 10, "the index below takes 8 + 2 bits");
        uint16_t top = (uint16_t)((uint32_t)(phase + (1UL << 21)) >> 16);
        uint8_t low = (uint8_t)top;
        uint16_t index = (uint16_t)((uint16_t)(top >> 8) << 2 | (uint8_t)(low >> 6));
        wave.sin_q7 = kSineTable.q7[index];
        wave.cos_q7 = kSineTable.q7[(index + SINE_TABLE_SIZE / 4) & (SINE_TABLE_SIZE - 1)];
        return plan;
    }

    /* Signed PWM counts of coil i in this tick from its gain; with constant
       `rolling` and i (the interrupt's unrolled writes) this folds to one
       16 x 8 multiply (inline on the AVR) or nothing. */
    static inline int16_t coil_counts(int16_t gain, bool rolling, uint8_t i, const Wave &wave)
        __attribute__((always_inline))
    {
        if (!rolling)
            return gain;
        int8_t w = coil_follows_cos(i) ? wave.cos_q7 : wave.sin_q7;
        return (int16_t)((int16_t)(gain * w + 64) >> 7);
    }

    /* advance() and coil_counts() for every coil (host tests, simulators). */
    void tick(int16_t counts[COIL_COUNT])
    {
        Wave wave;
        const CoilPlan *plan = advance(wave);
        for (uint8_t i = 0; i < COIL_COUNT; ++i)
            counts[i] = plan ? coil_counts(plan->gain[i], plan->rolling, i, wave) : 0;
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
    CoilPlan plans_[2];
    volatile uint8_t active_; /* 0 or 1: the published plan; kOff: all coils zero */
    uint8_t draft_;
    volatile uint16_t feed_ticks_[2];
    volatile uint8_t feed_slot_;
    volatile uint8_t feed_seq_;
    uint8_t seen_feed_;  /* interrupt only */
    uint16_t remaining_; /* interrupt only: ticks until the watchdog trips */
    volatile uint8_t trips_;
    volatile uint32_t ticks_;
    volatile uint32_t phase_;
};

#endif
