/* Compiler barrier: memory written before it is written before anything after
   it, so an interrupt that sees a flag or index also sees the data it guards.
   (One core, no caches: ordering the compiler's stores is all it takes.) */
#ifndef CELLBOT_BARRIER_H
#define CELLBOT_BARRIER_H

#define CELLBOT_BARRIER() __asm__ __volatile__("" ::: "memory")

#endif
