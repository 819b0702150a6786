#include "core/sine_table.h"

namespace {

/* sin(x) for |x| <= pi/2 by its Taylor series (terms to x^21: error < 1e-15,
   far below the table's 4e-3; the AVR evaluates this in its 32-bit double). */
constexpr double sin_series(double x)
{
    double term = x, sum = x;
    for (int n = 1; n <= 10; ++n) {
        term *= -x * x / ((2 * n) * (2 * n + 1));
        sum += term;
    }
    return sum;
}

constexpr double kPi = 3.14159265358979323846;

/* round(128 |sin|) at `step` of the first quadrant (0..256) */
constexpr uint8_t magnitude_of_step(int step)
{
    return (uint8_t)(sin_series(2.0 * kPi * step / SINE_TABLE_SIZE) * SINE_MAGNITUDE_FULL + 0.5);
}

constexpr SineMagnitudeTable make_table()
{
    SineMagnitudeTable table{};
    const int quarter = SINE_TABLE_SIZE / 4;
    for (int i = 0; i < SINE_HALF_STEPS; ++i) {
        /* on [0, pi): |sin x| = sin(min(x, pi - x)), |cos x| = sin(|pi/2 - x|) */
        table.sin_half[i] = magnitude_of_step(i <= quarter ? i : SINE_HALF_STEPS - i);
        table.cos_half[i] = magnitude_of_step(i <= quarter ? quarter - i : i - quarter);
    }
    return table;
}

}  // namespace

constexpr SineMagnitudeTable kSineMagnitude = make_table();
