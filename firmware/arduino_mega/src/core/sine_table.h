/* One period of sin in 1024 steps, Q15 (32767 = 1.0), computed by the compiler
   (C++14 constexpr), so no generated file and no start-up cost. It lives in
   RAM (2 KB of the Mega's 8 KB): the synthesis interrupt reads it with a plain
   load, and the core stays free of AVR program-memory accessors. */
#ifndef CELLBOT_SINE_TABLE_H
#define CELLBOT_SINE_TABLE_H

#include <stdint.h>

#define SINE_TABLE_BITS 10
#define SINE_TABLE_SIZE (1 << SINE_TABLE_BITS)

struct SineTable {
    int16_t q15[SINE_TABLE_SIZE];
};

extern const SineTable kSineTable;

#endif
