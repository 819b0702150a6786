/* CELLBOT_ATOMIC { ... }: a block the interrupts cannot split, for values the
   synthesis interrupt shares with the main loop that are wider than a byte.
   On the AVR interrupts are off inside (avr-libc's ATOMIC_BLOCK, which is
   also a compiler barrier, and the previous state comes back after); on the
   host (tests and simulators, one thread) a plain block. */
#ifndef CELLBOT_ATOMIC_H
#define CELLBOT_ATOMIC_H

#ifdef __AVR__
#include <util/atomic.h>
#define CELLBOT_ATOMIC ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
#else
#define CELLBOT_ATOMIC
#endif

#endif
