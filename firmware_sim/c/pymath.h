/* Python's arithmetic where it decides a result, so the compiled loops match the Python they
 * replaced bit for bit: min/max (NaN and ties: the first argument wins), float modulo (sign of the
 * divisor), and the angle wrap built on it. */
#ifndef COOP_PYMATH_H
#define COOP_PYMATH_H
#include <math.h>

#define PI 3.141592653589793
#define GRAVITY 9.80665
#define DEG (PI / 180.0)

static inline double py_min(double a, double b) { return b < a ? b : a; }   /* min(a, b) */
static inline double py_max(double a, double b) { return b > a ? b : a; }   /* max(a, b) */

static inline double py_mod(double a, double b)                            /* a % b */
{
    double m = fmod(a, b);
    if (m != 0.0) {
        if ((b < 0) != (m < 0))
            m += b;
    } else {
        m = copysign(0.0, b);
    }
    return m;
}

static inline double wrap_pi(double a) { return py_mod(a + PI, 2.0 * PI) - PI; }   /* to [-pi, pi) */

#endif
