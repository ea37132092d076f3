#include <math.h>
#include <string.h>

#include "rng.h"

static uint64_t splitmix64(uint64_t *x)
{
    uint64_t z = (*x += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t next_u64(uint64_t *s)
{
    const uint64_t result = rotl(s[0] + s[3], 23) + s[0];
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

void coop_rng_seed(uint64_t *state, uint64_t seed)
{
    uint64_t x = seed;
    for (int i = 0; i < 4; i++)
        state[i] = splitmix64(&x);
    state[4] = 0;
    state[5] = 0;
}

double coop_rng_uniform(uint64_t *state)
{
    return (double)(next_u64(state) >> 11) * 0x1.0p-53;
}

double coop_rng_normal(uint64_t *state)
{
    double kept;
    if (state[5]) {
        state[5] = 0;
        memcpy(&kept, &state[4], sizeof kept);
        return kept;
    }
    double u1 = 1.0 - coop_rng_uniform(state);           /* (0, 1]: log(u1) is finite */
    double u2 = coop_rng_uniform(state);
    double r = sqrt(-2.0 * log(u1));
    double angle = 6.283185307179586 * u2;
    kept = r * sin(angle);
    memcpy(&state[4], &kept, sizeof kept);
    state[5] = 1;
    return r * cos(angle);
}
