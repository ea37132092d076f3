/* Seeded random streams for the plant library: xoshiro256++ seeded by splitmix64, normals by
 * Box-Muller (the second value of each pair kept for the next draw). The whole state is
 * COOP_RNG_WORDS uint64 words in caller-owned memory (a numpy uint64 array), so a stream can be
 * copied, saved and restored with the plant it belongs to. Deterministic on every platform. */
#ifndef COOP_RNG_H
#define COOP_RNG_H
#include <stdint.h>

#define COOP_RNG_WORDS 6    /* s0..s3, the kept normal's bits, whether one is kept */

void coop_rng_seed(uint64_t *state, uint64_t seed);
double coop_rng_uniform(uint64_t *state);   /* [0, 1) with 53 random bits */
double coop_rng_normal(uint64_t *state);    /* N(0, 1) */

#endif
