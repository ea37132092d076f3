/* Wind at one vehicle: mean wind with an altitude profile, MIL-F-8785C Dryden turbulence and
 * "1 - cos" gusts. The model, its filters and their discretisation are described in bridge/wind.py,
 * which also owns the layout of w (its W_* constants mirror the enum below). */
#include <math.h>

#include "plantlib.h"

enum {
    W_DOWN_N, W_DOWN_E,                /* downwind unit vector (NED) */
    W_SPEED, W_UNIFORM, W_LOG_GAIN, W_Z0,
    W_TURBULENT, W_W20_KT,
    W_TIME,
    W_STEPS_TO_CHECK,                  /* substeps until V and h are compared with the key again */
    W_HAVE_KEY, W_KEY_DT, W_KEY_V, W_KEY_H,   /* (dt, V, h) the coefficients were computed for */
    W_COEF,                            /* COEF_N coefficients, see refresh() */
    W_STATE = W_COEF + 18,             /* unit-variance filter states: u, (z1, z2) of v, of w */
    W_UVW = W_STATE + 5,               /* last turbulence sample, wind axes */
    W_N_GUSTS = W_UVW + 3,
    W_GUSTS,                           /* COOP_WIND_MAX_GUSTS rows of COOP_WIND_GUST_N */
    W_N = W_GUSTS + COOP_WIND_MAX_GUSTS * COOP_WIND_GUST_N
};

/* Coefficients are recomputed only when V or h moved by more than this fraction, and that is
 * checked every few steps: V and h change slowly against the filters' time constants L/V
 * (>= 0.1 s) and a refresh costs ~10 filter steps. */
#define REFRESH_FRACTION 0.01
#define CHECK_EVERY_STEPS 16.0

#define FT_PER_M (1.0 / 0.3048)
#define KT_TO_M_S (1852.0 / 3600.0)
#define SQRT3 1.7320508075688772

/* Power-series coefficients of I_k(eps) = int_0^eps x^k exp(-2x) dx / eps^(k+1), n = 0..7:
 * (-2)^n / (n! (n + k + 1)). */
static const double SERIES[3][8] = {
    {1.0 / 1.0, -2.0 / 2.0, 4.0 / 6.0, -8.0 / 24.0, 16.0 / 120.0, -32.0 / 720.0, 64.0 / 5040.0, -128.0 / 40320.0},
    {1.0 / 2.0, -2.0 / 3.0, 4.0 / 8.0, -8.0 / 30.0, 16.0 / 144.0, -32.0 / 840.0, 64.0 / 5760.0, -128.0 / 45360.0},
    {1.0 / 3.0, -2.0 / 4.0, 4.0 / 10.0, -8.0 / 36.0, 16.0 / 168.0, -32.0 / 960.0, 64.0 / 6480.0, -128.0 / 50400.0},
};

static double horner(const double *coeffs, double x)
{
    double acc = 0.0;
    for (int n = 7; n >= 0; n--)
        acc = acc * x + coeffs[n];
    return acc;
}

void coop_wind_layout(int *sizes)
{
    sizes[0] = W_N;
    sizes[1] = W_COEF;
    sizes[2] = W_STATE;
    sizes[3] = W_GUSTS;
}

void coop_wind_dryden(double w20_kt, double alt_agl_m, double *sigma_scale)
{
    double h_ft = alt_agl_m * FT_PER_M;
    if (10.0 > h_ft)
        h_ft = 10.0;
    if (1000.0 < h_ft)
        h_ft = 1000.0;
    double base = 0.177 + 0.000823 * h_ft;
    double sigma_w = 0.1 * w20_kt * KT_TO_M_S;
    sigma_scale[0] = sigma_w / pow(base, 0.4);
    sigma_scale[1] = sigma_w;
    sigma_scale[2] = h_ft / pow(base, 1.2) / FT_PER_M;
    sigma_scale[3] = h_ft / FT_PER_M;
}

/* Cholesky factor of the exact one-step process-noise covariance of the scaled transverse filter.
 * Q11 ~ eps^3 / 3 cancels catastrophically in closed form for small eps, hence the series there
 * (truncation < 1e-9 relative at eps = 0.1). */
static void noise_cholesky(double eps, double *l)
{
    double i0, i1, i2;
    if (eps < 0.1) {
        i0 = eps * horner(SERIES[0], eps);
        i1 = eps * eps * horner(SERIES[1], eps);
        i2 = eps * eps * eps * horner(SERIES[2], eps);
    } else {
        double ex = exp(-2.0 * eps);
        i0 = 0.5 - 0.5 * ex;
        i1 = 0.25 - ex * (0.5 * eps + 0.25);
        i2 = 0.25 - ex * (0.5 * eps * eps + 0.5 * eps + 0.25);
    }
    double q11 = i2, q12 = i1 - i2, q22 = i0 - 2.0 * i1 + i2;
    double l11 = sqrt(0.0 > q11 ? 0.0 : q11);
    double l21 = l11 > 0.0 ? q12 / l11 : 0.0;
    double rest = q22 - l21 * l21;
    l[0] = l11;
    l[1] = l21;
    l[2] = sqrt(0.0 > rest ? 0.0 : rest);
}

void coop_wind_second_order(double eps, double *coef)
{
    double ex = exp(-eps);
    coef[0] = ex * (1.0 + eps);
    coef[1] = ex * eps;
    coef[2] = -ex * eps;
    coef[3] = ex * (1.0 - eps);
    noise_cholesky(eps, coef + 4);
}

static double clamped_height(double alt_agl_m)
{
    double floor_m = 10.0 / FT_PER_M;          /* below the 10 ft clamp nothing changes */
    return floor_m > alt_agl_m ? floor_m : alt_agl_m;
}

/* coef: sigma_u, sigma_w, rho_u, gain_u, then v's and w's second_order coefficients (7 each). */
static void refresh(double *w, double dt, double convection_m_s, double alt_agl_m)
{
    double ss[4];
    coop_wind_dryden(w[W_W20_KT], alt_agl_m, ss);
    double *coef = w + W_COEF;
    double eps_u = dt * convection_m_s / ss[2];
    coef[0] = ss[0];
    coef[1] = ss[1];
    coef[2] = exp(-eps_u);
    coef[3] = sqrt(-expm1(-2.0 * eps_u));
    coop_wind_second_order(eps_u, coef + 4);                              /* v: L_v = L_u */
    coop_wind_second_order(dt * convection_m_s / ss[3], coef + 11);
    w[W_HAVE_KEY] = 1.0;
    w[W_KEY_DT] = dt;
    w[W_KEY_V] = convection_m_s;
    w[W_KEY_H] = clamped_height(alt_agl_m);
}

static int needs_refresh(const double *w, double dt, double convection_m_s, double alt_agl_m)
{
    if (w[W_HAVE_KEY] == 0.0 || dt != w[W_KEY_DT])
        return 1;
    double key_v = w[W_KEY_V], key_h = w[W_KEY_H];
    return fabs(convection_m_s - key_v) > REFRESH_FRACTION * key_v
           || fabs(clamped_height(alt_agl_m) - key_h) > REFRESH_FRACTION * key_h;
}

double coop_wind_mean_speed(const double *w, double alt_agl_m)
{
    double speed = w[W_SPEED];
    if (w[W_UNIFORM] != 0.0 || speed == 0.0)
        return speed;
    double z0 = w[W_Z0];
    if (alt_agl_m <= z0)
        return 0.0;
    return w[W_LOG_GAIN] * log(alt_agl_m / z0);
}

void coop_wind_gust(const double *gust, double t_s, double *velocity_ned)
{
    double duration = gust[COOP_GUST_DURATION], hold = gust[COOP_GUST_HOLD];
    double tau = t_s - gust[COOP_GUST_START];
    double rise = 0.5 * duration;
    if (tau < 0.0 || tau > duration + hold || duration <= 0.0) {
        velocity_ned[0] = velocity_ned[1] = velocity_ned[2] = 0.0;
        return;
    }
    if (tau > rise + hold)
        tau -= hold;                   /* falling half */
    else if (tau > rise)
        tau = rise;                    /* plateau */
    double shape = 0.5 * (1.0 - cos(2.0 * 3.141592653589793 * tau / duration));
    velocity_ned[0] = gust[COOP_GUST_PEAK_N] * shape;
    velocity_ned[1] = gust[COOP_GUST_PEAK_E] * shape;
    velocity_ned[2] = gust[COOP_GUST_PEAK_D] * shape;
}

void coop_wind_step(double *w, uint64_t *rng, double dt, double alt_agl_m, double airspeed_m_s,
                    double *wind_ned)
{
    w[W_TIME] += dt;
    double mean = coop_wind_mean_speed(w, alt_agl_m);
    double dn = w[W_DOWN_N], de = w[W_DOWN_E];
    double wn = mean * dn, we = mean * de, wd = 0.0;
    if (w[W_TURBULENT] != 0.0 && dt > 0.0) {
        w[W_STEPS_TO_CHECK] -= 1.0;
        if (w[W_STEPS_TO_CHECK] <= 0.0 || dt != w[W_KEY_DT]) {
            w[W_STEPS_TO_CHECK] = CHECK_EVERY_STEPS;
            /* frozen-turbulence convection speed V = max(|V_air|, |W_mean|, 1 m/s) */
            double convection = airspeed_m_s;
            if (fabs(mean) > convection)
                convection = fabs(mean);
            if (1.0 > convection)
                convection = 1.0;
            if (needs_refresh(w, dt, convection, alt_agl_m))
                refresh(w, dt, convection, alt_agl_m);
        }
        const double *c = w + W_COEF;
        const double *v = c + 4, *vw = c + 11;     /* f11 f12 f21 f22 l11 l21 l22 */
        double n0 = coop_rng_normal(rng), n1 = coop_rng_normal(rng), n2 = coop_rng_normal(rng);
        double n3 = coop_rng_normal(rng), n4 = coop_rng_normal(rng);
        double *x = w + W_STATE;
        double x0 = c[2] * x[0] + c[3] * n0;
        double v1 = v[0] * x[1] + v[1] * x[2] + v[4] * n1;
        double v2 = v[2] * x[1] + v[3] * x[2] + v[5] * n1 + v[6] * n2;
        double w1 = vw[0] * x[3] + vw[1] * x[4] + vw[4] * n3;
        double w2 = vw[2] * x[3] + vw[3] * x[4] + vw[5] * n3 + vw[6] * n4;
        x[0] = x0;
        x[1] = v1;
        x[2] = v2;
        x[3] = w1;
        x[4] = w2;
        double u = c[0] * x0, lateral = c[0] * (v1 + SQRT3 * v2), vertical = c[1] * (w1 + SQRT3 * w2);
        w[W_UVW] = u;
        w[W_UVW + 1] = lateral;
        w[W_UVW + 2] = vertical;
        wn += u * dn - lateral * de;
        we += u * de + lateral * dn;
        wd += vertical;
    }
    int n_gusts = (int)w[W_N_GUSTS];
    for (int i = 0; i < n_gusts; i++) {
        double g[3];
        coop_wind_gust(w + W_GUSTS + i * COOP_WIND_GUST_N, w[W_TIME], g);
        wn += g[0];
        we += g[1];
        wd += g[2];
    }
    wind_ned[0] = wn;
    wind_ned[1] = we;
    wind_ned[2] = wd;
}
