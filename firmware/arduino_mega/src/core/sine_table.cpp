#include "core/sine_table.h"

namespace {

/* sin(x) for |x| <= pi/2 by its Taylor series (terms to x^21: error < 1e-15,
   far below Q7's 4e-3; the AVR evaluates this in its 32-bit double). */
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

constexpr int8_t q7_sin_of_index(int i)
{
    /* fold into the first quadrant, keep the sign */
    int quadrant = i / (SINE_TABLE_SIZE / 4), within = i % (SINE_TABLE_SIZE / 4);
    int folded = (quadrant % 2 == 0) ? within : SINE_TABLE_SIZE / 4 - within;
    double s = sin_series(2.0 * kPi * folded / SINE_TABLE_SIZE);
    int8_t magnitude = (int8_t)(s * 127.0 + 0.5);
    return quadrant < 2 ? magnitude : (int8_t)-magnitude;
}

constexpr SineTable make_table()
{
    SineTable table{};
    for (int i = 0; i < SINE_TABLE_SIZE; ++i)
        table.q7[i] = q7_sin_of_index(i);
    return table;
}

}  // namespace

constexpr SineTable kSineTable = make_table();
