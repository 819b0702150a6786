/* The synthesised coil duties against the analytic field of SPEC.md: sample by
   sample within quantisation, and as a reconstructed rotating field (heading
   <= 0.5 degree, frequency <= 0.1 %), phase-continuous across commands. */
#include <math.h>

#include <vector>

#include "check.h"
#include "core/field_plan.h"
#include "rig.h"

namespace {

const double kPi = 3.14159265358979323846;
const int kSign[COIL_COUNT] = {1, -1, 1, -1, 1, -1};
const int kAxis[COIL_COUNT] = {0, 0, 1, 1, 2, 2};

struct Field {
    double x, y, z;
};

/* What a rig with default wiring makes of the duties: B = 0.5 (d+ - d-). */
Field field_of(const int16_t counts[COIL_COUNT])
{
    return Field{0.5 * (counts[0] - counts[1]) / PWM_TOP, 0.5 * (counts[2] - counts[3]) / PWM_TOP,
                 0.5 * (counts[4] - counts[5]) / PWM_TOP};
}

struct Fit {
    double frequency_hz, heading_rad;
};

/* Rotation frequency from the unwrapped rotation angle (least squares slope),
   heading as the principal direction of the horizontal field, its sign taken
   from the chirality relation Bh . d = chirality A sin(phi). */
Fit fit_rotation(const std::vector<Field> &samples, double rate_hz, int chirality, double heading_hint)
{
    double sxx = 0, syy = 0, sxy = 0;
    for (const Field &b : samples) {
        sxx += b.x * b.x;
        syy += b.y * b.y;
        sxy += b.x * b.y;
    }
    double heading = 0.5 * atan2(2 * sxy, sxx - syy);
    if (cos(heading - heading_hint) < 0)
        heading += kPi;
    double dx = cos(heading), dy = sin(heading);
    double previous = 0, unwrapped = 0, st = 0, sa = 0, stt = 0, sta = 0;
    for (size_t k = 0; k < samples.size(); ++k) {
        const Field &b = samples[k];
        double angle = atan2(chirality * (b.x * dx + b.y * dy), b.z);
        if (k > 0) {
            double step = angle - previous;
            step -= 2 * kPi * floor((step + kPi) / (2 * kPi));
            unwrapped += step;
        }
        previous = angle;
        double t = k / rate_hz;
        st += t;
        sa += unwrapped;
        stt += t * t;
        sta += t * unwrapped;
    }
    double n = (double)samples.size();
    double slope = (n * sta - st * sa) / (n * stt - st * st);
    return Fit{slope / (2 * kPi), heading};
}

double wrap_angle(double a) { return a - 2 * kPi * floor((a + kPi) / (2 * kPi)); }

}  // namespace

TEST(waveform_matches_analytic_field_within_quantisation)
{
    const float f = 3.7f, heading = 0.9f, amplitude = 0.8f;
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(f, heading, amplitude));
    /* output rounding 0.5 count, coefficient rounding 0.5, wave rounding (0.5/128 of the amplitude),
       table phase step (pi/1024 at full slope) */
    const double full = PWM_TOP * amplitude;
    const double bound = 0.5 + 0.5 + full * 0.5 / SINE_MAGNITUDE_FULL + full * kPi / SINE_TABLE_SIZE;
    double worst = 0;
    for (int k = 0; k < 30000; ++k) {
        if (k % 1000 == 0)
            rig.send(CB_MSG_HEARTBEAT);
        rig.tick();
        double phi = 2 * kPi * rig.synthesizer.phase() / 4294967296.0;
        double b[3] = {amplitude * sin(phi) * cos(heading), amplitude * sin(phi) * sin(heading), amplitude * cos(phi)};
        for (int i = 0; i < COIL_COUNT; ++i) {
            double expected = kSign[i] * b[kAxis[i]] * PWM_TOP;
            double error = fabs(rig.counts[i] - expected);
            worst = error > worst ? error : worst;
        }
    }
    CHECK_MSG(worst <= bound, "worst error %.3f counts > bound %.3f", worst, bound);
    CHECK_MSG(worst > 0.3, "worst error %.3f: suspiciously exact, is the check reading the outputs?", worst);
}

TEST(rotation_frequency_and_heading_match_command)
{
    const float cases[][3] = {{1.0f, 0.0f, 1.0f}, {2.5f, 0.75f, 0.5f}, {7.0f, -2.0f, 0.8f}, {19.5f, 3.0f, 0.3f},
                              {4.0f, 6.2f, 0.8f}};
    for (const auto &c : cases) {
        TestRig rig;
        rig.send(CB_MSG_SET_ROLLING, rolling(c[0], c[1], c[2]));
        std::vector<Field> samples;
        for (int k = 0; k < 2 * (int)SYNTHESIS_RATE_HZ; ++k) {
            rig.tick();
            if (k % 1000 == 0) {
                rig.send(CB_MSG_HEARTBEAT);
                rig.replies();
            }
            samples.push_back(field_of(rig.counts));
        }
        Fit fit = fit_rotation(samples, SYNTHESIS_RATE_HZ, DEFAULT_CHIRALITY, c[1]);
        double heading_error_deg = fabs(wrap_angle(fit.heading_rad - c[1])) * 180 / kPi;
        double frequency_error = fabs(fit.frequency_hz - c[0]) / c[0];
        CHECK_MSG(heading_error_deg <= 0.5, "f %.1f heading %.2f: heading error %.3f deg", c[0], c[1],
                  heading_error_deg);
        CHECK_MSG(frequency_error <= 0.001, "f %.1f: frequency error %.5f %%", c[0], frequency_error * 100);
    }
}

TEST(command_change_keeps_phase)
{
    TestRig rig;
    rig.send(CB_MSG_SET_ROLLING, rolling(5.0f, 0.3f, 1.0f));
    rig.run_ms(123);
    uint32_t before = rig.synthesizer.phase();
    double bz_before = field_of(rig.counts).z;
    rig.send(CB_MSG_SET_ROLLING, rolling(11.0f, 2.0f, 1.0f));
    rig.tick();
    uint32_t increment = (uint32_t)(11.0 * 4294967296.0 / SYNTHESIS_RATE_HZ + 0.5);
    CHECK_MSG(rig.synthesizer.phase() - before == increment, "phase jumped by %u, expected %u",
              rig.synthesizer.phase() - before, increment);
    /* Bz = A cos(phi) moves at most by one tick's rotation plus quantisation */
    double step = fabs(field_of(rig.counts).z - bz_before);
    CHECK_MSG(step <= 2 * kPi * 11.0 / SYNTHESIS_RATE_HZ + 2.0 / PWM_TOP, "Bz jumped by %.4f", step);
}

TEST(sine_tables_are_rounded_magnitudes_of_sin_and_cos)
{
    int worst = 0;
    for (int i = 0; i < SINE_TABLE_SIZE / 2; ++i) {
        double x = 2 * kPi * i / SINE_TABLE_SIZE;
        int sin_error = abs(kSineMagnitude.sin_half[i] - (int)lround(SINE_MAGNITUDE_FULL * fabs(sin(x))));
        int cos_error = abs(kSineMagnitude.cos_half[i] - (int)lround(SINE_MAGNITUDE_FULL * fabs(cos(x))));
        worst = sin_error > worst ? sin_error : worst;
        worst = cos_error > worst ? cos_error : worst;
    }
    CHECK_MSG(worst == 0, "tables differ from round(128 |sin|), round(128 |cos|) by %d", worst);
}

TEST(phase_increment_is_specs_rounding_exactly)
{
    /* SPEC 7.3: round(f 2^32 / R). Reference in double: f * 2^32 is exact and
       f 2^32 / R is never within double rounding of a half unless it is one. */
    const uint32_t rates[] = {SYNTHESIS_RATE_HZ, 8000, 1000, 16000};
    uint32_t seed = 12345;
    int checked = 0;
    for (uint32_t rate : rates) {
        for (int k = 0; k < 20000; ++k) {
            seed = seed * 1103515245u + 12345u;
            float f = (k < 10000) ? (float)(seed >> 8) / (float)(1u << 24) * 100.0f  /* 0..100 Hz */
                                  : (float)k / 1000.0f;                             /* round decimals */
            double reference = floor((double)f * 4294967296.0 / rate + 0.5);
            uint32_t got = phase_increment(f, rate);
            CHECK_MSG(got == (uint32_t)reference, "f %.9g R %u: %u, SPEC %.0f", (double)f, rate, got, reference);
            ++checked;
        }
    }
    /* ties round up: 625 * 2^-29 Hz at 10 kHz is exactly half a count */
    CHECK(phase_increment(ldexpf(625.0f, -29), 10000) == 1);
    CHECK(phase_increment(0.0f, 10000) == 0 && phase_increment(-0.0f, 10000) == 0);
    CHECK(phase_increment(1e-40f, 10000) == 0); /* subnormal */
    CHECK(phase_increment(100.0f, 10000) == 42949673u);
    CHECK(phase_increment(7.0f, 10000) == 3006477u);  /* 3006477.1 */
    CHECK(checked == 80000);
}

TEST(duties_never_exceed_the_limit)
{
    /* the planner clamps every gain; the tick cannot exceed |gain| */
    cb_set_config_t config = config_defaults();
    const int16_t limits[] = {LIMIT_COIL_DUTY_COUNTS, 100};
    for (int16_t limit : limits) {
        PlanScale scale{SYNTHESIS_RATE_HZ, PWM_TOP, limit};
        for (int command = 0; command < 40; ++command) {
            Synthesizer synthesizer(SYNTHESIS_TICKS_PER_MS);
            CoilPlan &plan = synthesizer.draft();
            float heading = command * 0.37f - 6.5f;
            if (command % 2)
                plan_rolling(config, scale, 0.5f * command, heading, 1.0f, plan);
            else
                plan_static(config, scale, cosf(heading), sinf(heading), command % 4 ? 1.0f : -1.0f, plan);
            synthesizer.publish(60000);
            int16_t counts[COIL_COUNT];
            int worst = 0;
            for (int k = 0; k < 4000; ++k) {
                synthesizer.tick(counts);
                for (int16_t v : counts)
                    worst = abs(v) > worst ? abs(v) : worst;
            }
            CHECK_MSG(worst <= limit, "command %d: |counts| %d > limit %d", command, worst, limit);
            CHECK_MSG(worst >= limit * 7 / 10, "command %d: |counts| only %d: is the field on?", command, worst);
        }
    }
}

TEST(plan_maps_axes_signs_and_gains_to_coils)
{
    cb_set_config_t config = config_defaults();
    config.coil_gain[2] = 0.5f;
    config.coil_sign[5] = 0;
    PlanScale scale{SYNTHESIS_RATE_HZ, PWM_TOP, PWM_TOP};
    CoilPlan plan;
    plan_static(config, scale, 0.2f, -0.4f, 1.0f, plan);
    CHECK(!plan.rolling && plan.phase_increment == 0);
    CHECK(plan.magnitude[0] == 51 && plan.magnitude[1] == 51);   /* +X, -X: +-0.2 */
    CHECK(plan.magnitude[2] == 51 && plan.magnitude[3] == 102);  /* +Y half gain, -Y */
    CHECK(plan.magnitude[4] == 255 && plan.magnitude[5] == 0);   /* -Z disabled */
    CHECK(plan.negative == 0x06);                                /* -X and +Y */
    CHECK(plan_driven_coils(plan) == 0x1F);
    config.chirality = -1;
    plan_rolling(config, scale, 2.0f, 0.0f, 1.0f, plan);
    CHECK(plan.rolling && plan.phase_increment == phase_increment(2.0f, SYNTHESIS_RATE_HZ));
    CHECK(plan.magnitude[0] == 255 && plan.magnitude[1] == 255 && (plan.negative & 0x03) == 0x01); /* chirality sin */
    CHECK(plan.magnitude[4] == 255 && plan.magnitude[5] == 0 && plan.magnitude[2] == 0);
}

TEST(synthesizer_watchdog_switches_off_at_the_deadline_tick)
{
    Synthesizer synthesizer(SYNTHESIS_TICKS_PER_MS);
    cb_set_config_t config = config_defaults();
    PlanScale scale{SYNTHESIS_RATE_HZ, PWM_TOP, PWM_TOP};
    plan_static(config, scale, 0.5f, 0.0f, 0.0f, synthesizer.draft());
    synthesizer.publish(100);
    int16_t counts[COIL_COUNT];
    for (int k = 1; k < 100; ++k)
        synthesizer.tick(counts);
    CHECK(synthesizer.is_on() && counts[0] != 0);
    synthesizer.tick(counts);
    CHECK(!synthesizer.is_on() && counts[0] == 0 && synthesizer.trip_count() == 1);
}
