/* One period of sin in 1024 steps, Q7 (127 = 1.0), computed by the compiler
   (C++14 constexpr), so no generated file and no start-up cost. Q7 matches
   the 8-bit PWM (one count of amplitude at most) and lets the interrupt use
   the AVR's 8-bit multiplier; the table lives in RAM (1 KB of the Mega's
   8 KB), read with a plain load, so the core needs no AVR flash accessors. */
#ifndef CELLBOT_SINE_TABLE_H
#define CELLBOT_SINE_TABLE_H

#include <stdint.h>

#define SINE_TABLE_BITS 10
#define SINE_TABLE_SIZE (1 << SINE_TABLE_BITS)

struct SineTable {
    int8_t q7[SINE_TABLE_SIZE];
};

extern const SineTable kSineTable;

#endif
