/* Direct digital synthesis of the coil duties, shared between the main loop
   (which plans) and the synthesis interrupt (which ticks).

   Every tick the 32-bit phase accumulator advances by the plan's increment,
   round(2^32 f / R), so a command change (a new plan) never resets it: the
   rotation stays phase-continuous. Everything that does not change between
   ticks is in the plan, computed once per command by the main loop: coil i's
   coefficient as a magnitude in PWM counts and a sign. In a rolling plan coil
   i gets coefficient * sin(phase) (x and y coils) or * cos(phase) (z coils);
   in a static plan the coefficient itself. So a rolling tick is one 32-bit
   add, two table loads (|sin|, |cos|), the signs from the phase's quadrant,
   and per coil one fractional multiply and two compare-register writes. |sin| <= 1, so no tick exceeds the magnitude, which the planner
   bounds by the duty limit.

   Plans are double-buffered: the loop writes the draft slot, then publishes
   it with one byte store (the mode: which slot, rolling or static); the
   interrupt reads the published slot from the next tick on. The command
   watchdog is a deadline on the tick count checked in the same interrupt, so
   the field goes off in the very tick the timeout ends, whatever the main
   loop does. */
#ifndef CELLBOT_SYNTHESIZER_H
#define CELLBOT_SYNTHESIZER_H

#include <stdint.h>

#include "config.h"
#include "core/atomic.h"
#include "core/sine_table.h"

#define COIL_COUNT 6

struct CoilPlan {
    uint32_t phase_increment;
    uint8_t rolling;                /* 1: coefficient times the coil's wave; 0: the coefficient */
    uint8_t negative;               /* bit i: coil i's coefficient is negative */
    uint8_t magnitude[COIL_COUNT];  /* |coefficient| in PWM counts */
};

/* Coils +X -X +Y -Y follow sin(phase), +Z -Z cos(phase) (SPEC.md's rolling field). */
constexpr bool coil_follows_cos(uint8_t coil) { return coil >= 4; }

/* Coils whose wave is negative in each quarter of the period: the sin coils
   (bits 0-3) in the second half, the cos coils (bits 4-5) in the middle two. */
constexpr uint8_t kSinCoils = 0x0F, kCosCoils = 0x30;
constexpr uint8_t kQuadrantNegative[4] = {0, kCosCoils, kSinCoils | kCosCoils, kSinCoils};

/* 2 a b in 16 bits: the AVR's fractional multiply, one instruction (plain
   8 x 8 multiplies of one factor by several others become 16 x 16 ones
   once the compiler shares the factor's zero extension). */
static inline uint16_t twice_product(uint8_t a, uint8_t b) __attribute__((always_inline));
static inline uint16_t twice_product(uint8_t a, uint8_t b)
{
#ifdef __AVR__
    return __builtin_avr_fmul(a, b);
#else
    return (uint16_t)(2u * a * b);
#endif
}

class Synthesizer {
public:
    /* The published mode: off, or the slot (bit 0) and whether it rolls. */
    static const uint8_t kOff = 0x80, kSlotBit = 0x01, kRollingBit = 0x02;

    explicit Synthesizer(uint8_t ticks_per_ms)
        : ticks_per_ms_(ticks_per_ms), mode_(kOff), draft_(0), deadline_low_(0), deadline_high_(0), trips_(0), ticks_low_(0),
          ticks_middle_(0), ticks_high_(0), phase_(kHalfStep)
    {
    }

    /* ---- main loop side ---- */

    /* The slot the interrupt is not reading; fill it, then publish(). */
    CoilPlan &draft()
    {
        draft_ = (mode_ == 0 || mode_ == kRollingBit) ? 1 : 0;
        return plans_[draft_];
    }

    /* Synthesise the draft from the next tick on; the field goes off after
       `ticks_left` ticks unless fed again. */
    void publish(uint16_t ticks_left)
    {
        uint8_t mode = (uint8_t)(draft_ | (plans_[draft_].rolling ? kRollingBit : 0));
        CELLBOT_ATOMIC
        {
            set_deadline(ticks_left);
            mode_ = mode;
        }
    }

    /* Restart the watchdog: the field goes off `ticks_left` ticks from now. */
    void feed(uint16_t ticks_left)
    {
        CELLBOT_ATOMIC
        {
            set_deadline(ticks_left);
        }
    }

    /* All coils to zero from the next tick on. */
    void switch_off() { mode_ = kOff; }

    bool is_on() const { return mode_ != kOff; }
    uint8_t trip_count() const { return trips_; }
    uint32_t ticks() const
    {
        uint32_t high;
        uint8_t middle, low;
        CELLBOT_ATOMIC
        {
            high = ticks_high_;
            middle = ticks_middle_;
            low = ticks_low_;
        }
        return high << 16 | (uint32_t)middle << 8 | low;
    }
    uint32_t uptime_ms() const { return ticks() / ticks_per_ms_; }
    uint8_t ticks_per_ms() const { return ticks_per_ms_; }
    /* The SPEC's accumulator. */
    uint32_t phase() const
    {
        uint32_t phase;
        CELLBOT_ATOMIC
        {
            phase = phase_;
        }
        return phase - kHalfStep;
    }

    /* ---- interrupt side: one synthesis period ---- */

    /* What every coil of this tick needs besides its magnitude. */
    struct Wave {
        uint8_t sin_magnitude, cos_magnitude; /* |sin(phase)|, |cos(phase)|, 128 = 1 (static: 128) */
        uint8_t negative;                     /* bit i: coil i's output is negative this tick */
    };

    /* Advance the clock and the watchdog by one tick. Returns this tick's
       mode: kOff (all coils 0) or which plan and how. */
    inline uint8_t advance() __attribute__((always_inline))
    {
        uint8_t low = (uint8_t)(ticks_low_ + 1);
        ticks_low_ = low;
        if (low == 0) {
            uint8_t middle = (uint8_t)(ticks_middle_ + 1);
            ticks_middle_ = middle;
            if (middle == 0)
                ticks_high_ = (uint16_t)(ticks_high_ + 1);
        }
        uint8_t mode = mode_;
        if (mode == kOff)
            return kOff;
        /* the deadline's low byte matches once in 256 ticks; only then the rest */
        if (low == deadline_low_ && ticks_middle_ == deadline_high_) {
            mode_ = kOff;
            trips_ = (uint8_t)(trips_ + 1);
            return kOff;
        }
        return mode;
    }

    /* The plan in `slot` (the interrupt names the slot as a constant, so
       every plan field is a load from a fixed address). */
    const CoilPlan &plan(uint8_t slot) const { return plans_[slot]; }

    /* A static plan's tick: every coil its coefficient. */
    static inline Wave static_wave(const CoilPlan &plan) __attribute__((always_inline))
    {
        return Wave{SINE_MAGNITUDE_FULL, SINE_MAGNITUDE_FULL, plan.negative};
    }

    /* A rolling plan's tick: advance the phase, return the wave there. */
    inline Wave rolling_wave(const CoilPlan &plan) __attribute__((always_inline))
    {
        uint32_t phase = phase_ + plan.phase_increment;
        phase_ = phase;
        return wave_at(plan, phase);
    }

    /* The rolling wave at a stored phase (accumulator + half a step). */
    static inline Wave wave_at(const CoilPlan &plan, uint32_t phase) __attribute__((always_inline))
    {
        /* nearest of 1024 steps: the top 10 bits (phase is the accumulator
           plus half a step), from the top 16 (a 32-bit shift is a loop here);
           its top 2 bits are the quadrant */
        static_assert(SINE_TABLE_BITS == 10, "the step below is the top 10 of 16 bits");
        uint16_t step = (uint16_t)(phase >> 16) >> 6;
        uint8_t quadrant = (uint8_t)(step >> 8);
        Wave wave;
        wave.sin_magnitude = kSineMagnitude.sin_half[step & (SINE_HALF_STEPS - 1)];
        wave.cos_magnitude = kSineMagnitude.cos_half[step & (SINE_HALF_STEPS - 1)];
        wave.negative = plan.negative ^ kQuadrantNegative[quadrant];
        return wave;
    }

    /* PWM counts of coil i in this tick: round(magnitude * wave / 128). With
       constant i (the interrupt's unrolled writes) this is one fractional
       multiply (2 a b in 16 bits, no overflow as wave <= 128) and the high
       byte; never above the magnitude, and exactly it at wave 128. */
    static inline uint8_t coil_magnitude(uint8_t magnitude, uint8_t i, const Wave &wave)
        __attribute__((always_inline))
    {
        uint8_t w = coil_follows_cos(i) ? wave.cos_magnitude : wave.sin_magnitude;
        return (uint8_t)((uint16_t)(twice_product(magnitude, w) + 128u) >> 8);
    }

    static inline bool coil_negative(uint8_t i, const Wave &wave) __attribute__((always_inline))
    {
        return (wave.negative >> i) & 1u;
    }

    /* One whole tick as signed counts per coil (host tests, simulators). */
    void tick(int16_t counts[COIL_COUNT])
    {
        uint8_t mode = advance();
        const CoilPlan &p = plan(mode & kSlotBit);
        Wave w = mode == kOff ? Wave{0, 0, 0} : (mode & kRollingBit) ? rolling_wave(p) : static_wave(p);
        signed_counts(p, w, counts);
    }

    /* The newest tick as the interrupt computed it (SPEC 7.5's FIELD_SAMPLE):
       its number, the accumulator after it, and every coil's signed counts,
       recomputed from the published plan at that phase. */
    struct Sample {
        uint32_t tick;
        uint32_t phase;
        int16_t counts[COIL_COUNT];
    };
    void sample(Sample &out) const
    {
        uint8_t mode;
        uint32_t phase;
        CELLBOT_ATOMIC
        {
            out.tick = (uint32_t)ticks_high_ << 16 | (uint32_t)ticks_middle_ << 8 | ticks_low_;
            phase = phase_;
            mode = mode_;
        }
        out.phase = phase - kHalfStep;
        const CoilPlan &p = plan(mode & kSlotBit);
        Wave w = mode == kOff ? Wave{0, 0, 0} : (mode & kRollingBit) ? wave_at(p, phase) : static_wave(p);
        signed_counts(p, w, out.counts);
    }

    /* The full tick number of the newest watchdog deadline, given the tick
       count `now` at or after it (the deadline keeps its low 16 bits). */
    uint32_t deadline_tick(uint32_t now) const
    {
        uint16_t deadline = (uint16_t)((uint16_t)deadline_high_ << 8 | deadline_low_);
        return now - (uint16_t)((uint16_t)now - deadline);
    }

private:
    static void signed_counts(const CoilPlan &p, const Wave &w, int16_t counts[COIL_COUNT])
    {
        for (uint8_t i = 0; i < COIL_COUNT; ++i) {
            int16_t m = coil_magnitude(p.magnitude[i], i, w);
            counts[i] = coil_negative(i, w) ? (int16_t)-m : m;
        }
    }

    /* Half a table step, so the top 10 bits of phase_ are the nearest step. */
    static const uint32_t kHalfStep = 1UL << (31 - SINE_TABLE_BITS);

    /* In CELLBOT_ATOMIC: the tick count then, plus `ticks_left` (>= 1). */
    void set_deadline(uint16_t ticks_left)
    {
        uint16_t now = (uint16_t)((uint16_t)ticks_middle_ << 8 | ticks_low_);
        uint16_t deadline = (uint16_t)(now + (ticks_left ? ticks_left : 1));
        deadline_low_ = (uint8_t)deadline;
        deadline_high_ = (uint8_t)(deadline >> 8);
    }

    const uint8_t ticks_per_ms_;
    CoilPlan plans_[2];
    volatile uint8_t mode_; /* kOff, or the published slot | kRollingBit if it rolls */
    uint8_t draft_;
    uint8_t deadline_low_, deadline_high_; /* low 16 bits of the tick count at which the watchdog trips */
    volatile uint8_t trips_;
    /* the tick count in bytes, so a tick carries past the lowest only once in 256 */
    volatile uint8_t ticks_low_, ticks_middle_;
    volatile uint16_t ticks_high_;
    volatile uint32_t phase_;      /* the SPEC's accumulator + kHalfStep */
};

#endif
