/* The helicopter's inner loops for one cycle (firmware_sim/heli/control.py describes the cascade):
 * input shaping of the attitude target -> quaternion attitude error -> body-rate PID with
 * feed-forward -> cyclic and tail rotor, plus the collective slew and its yaw feed-forward. */
#include <math.h>

#include "kernels.h"
#include "pymath.h"

static double clamp_abs(double x, double lim) { return x > lim ? lim : (x < -lim ? -lim : x); }

/* ArduPilot-style square-root controller: rate toward err, linear (gain k) near zero and limited
 * so that the target can still stop at accel. */
static double sqrt_rate(double err, double k, double accel)
{
    if (accel <= 0.0)
        return k * err;
    double linear = accel / (k * k);
    if (err > linear)
        return sqrt(2.0 * accel * (err - 0.5 * linear));
    if (err < -linear)
        return -sqrt(2.0 * accel * (-err - 0.5 * linear));
    return k * err;
}

/* Square-root approach of one shaped angle to its target (plus a rate feed-forward), rate- and
 * acceleration-limited; sets the shaped rate and returns the shaped angular acceleration (for the
 * flap-lag feed-forward). The caller advances the angle. */
static double shape_axis(double *s, int axis, double err, double k, double acc, double lim, double ff, double dt)
{
    double want = clamp_abs(sqrt_rate(err, k, acc) + ff, lim);
    if (acc > 0.0) {
        double dv = acc * dt;
        double r = s[S_SRATE + axis];
        want = want > r + dv ? r + dv : (want < r - dv ? r - dv : want);
    }
    double shaped_acc = (want - s[S_SRATE + axis]) / dt;
    s[S_SRATE + axis] = want;
    return shaped_acc;
}

/* P + I + D (on the measurement, filtered) + FF for one axis; the integrator leaks on the ground
 * and holds while the output is saturated in the error's direction. */
static double rate_pid(double *s, const double *g, int axis, double e, double ff, int integrate, int leak_only,
                       double leak, double dt)
{
    int base = G_RATE_PID + 5 * axis;
    double kp = g[base], ki = g[base + 1], kd = g[base + 2], kff = g[base + 3], ilim = g[base + 4];
    double sat = s[S_SAT + axis];
    if (leak_only)
        s[S_INT + axis] *= leak;
    else if (integrate && !((sat > 0 && e > 0.0) || (sat < 0 && e < 0.0)))
        s[S_INT + axis] = clamp_abs(s[S_INT + axis] + ki * e * dt, ilim);
    return kff * ff + kp * e + s[S_INT + axis] - kd * s[S_RATE_D + axis];
}

/* Clamp to [-1, 1] and set the axis's saturation flag; a NaN gives 0 and *nan_seen. */
static double limit_output(double *s, int axis, double u, int *nan_seen)
{
    if (-1.0 < u && u < 1.0) {
        s[S_SAT + axis] = 0.0;
        return u;
    }
    if (u >= 1.0) {
        s[S_SAT + axis] = 1.0;
        return 1.0;
    }
    if (u <= -1.0) {
        s[S_SAT + axis] = -1.0;
        return -1.0;
    }
    *nan_seen = 1;
    return 0.0;
}

double coop_heli_begin_cycle(double *s, double *g, double dt)
{
    if (!(1e-5 < dt && dt < 0.1))                  /* also NaN: the nominal step */
        dt = 0.0025;
    if (dt != s[S_DT_LAST]) {
        s[S_DT_LAST] = dt;
        g[G_DTERM] = dt / (dt + 1.0 / (2.0 * PI * g[G_DTERM_CUTOFF_HZ]));
    }
    s[S_RUN_TIME] += dt;
    if (s[S_SPOOLED] == 0.0 && s[S_RUN_TIME] >= g[G_RUNUP_TIME])
        s[S_SPOOLED] = 1.0;
    s[S_OUTER_DT] += dt;
    return dt;
}

/* A NaN reached an output (a NaN estimate or parameter): clear the loop states (its output is 0). */
static void recover(double *s)
{
    for (int i = 0; i < 3; i++)
        s[S_INT + i] = s[S_RATE_D + i] = s[S_SRATE + i] = 0.0;
    s[S_PREV_VALID] = 0.0;
    s[S_SHAPED_VALID] = 0.0;
    s[S_NAN_SEEN] = 1.0;
}

void coop_heli_inner(double *s, const double *g, const double *est, double dt)
{
    double wp = est[EST_OMEGA], wq = est[EST_OMEGA + 1], wr = est[EST_OMEGA + 2];
    double roll = est[EST_EULER], pitch = est[EST_EULER + 1], yaw = est[EST_EULER + 2];
    double qw = est[EST_Q], qx = est[EST_Q + 1], qy = est[EST_Q + 2], qz = est[EST_Q + 3];
    int override = s[S_OVERRIDE] != 0.0, on_ground = s[S_ON_GROUND] != 0.0, spooled = s[S_SPOOLED] != 0.0;
    /* Collective slew (the servo is slower still; this keeps the tail feed-forward in step). */
    double step = g[G_COL_SLEW] * dt;
    double col = s[S_COLLECTIVE], col_cmd = s[S_COLLECTIVE_CMD];
    col = fabs(col_cmd - col) <= step ? col_cmd : (col_cmd > col ? col + step : col - step);
    if (s[S_SHAPED_VALID] == 0.0) {
        s[S_SHAPED] = roll;
        s[S_SHAPED + 1] = pitch;
        s[S_SHAPED + 2] = yaw;
        s[S_SHAPED_VALID] = 1.0;
    }
    double sacc_r = 0.0, sacc_p = 0.0, sacc_y = 0.0;
    double rp, rq, rr;
    if (override) {
        rp = s[S_OVERRIDE_P];
        rq = s[S_OVERRIDE_Q];
        rr = s[S_OVERRIDE_R];
        /* the shaped target follows the vehicle so releasing the override is bumpless */
        s[S_SHAPED] = roll;
        s[S_SHAPED + 1] = pitch;
        s[S_SHAPED + 2] = yaw;
        s[S_SRATE] = s[S_SRATE + 1] = s[S_SRATE + 2] = 0.0;
    } else {
        /* ---- input shaping of the attitude target (roll, pitch, yaw) ---- */
        double k = g[G_INPUT_K];
        double yaw_rate_ff = s[S_YAW_RATE_FF];
        sacc_r = shape_axis(s, 0, s[S_ATT_ROLL] - s[S_SHAPED], k, g[G_ACC_R], g[G_RMAX_P], 0.0, dt);
        s[S_SHAPED] += s[S_SRATE] * dt;
        sacc_p = shape_axis(s, 1, s[S_ATT_PITCH] - s[S_SHAPED + 1], k, g[G_ACC_P], g[G_RMAX_Q], 0.0, dt);
        s[S_SHAPED + 1] += s[S_SRATE + 1] * dt;
        /* yaw (wrapped), limited to the auto yaw rate plus the feed-forward */
        sacc_y = shape_axis(s, 2, wrap_pi(s[S_ATT_YAW] - s[S_SHAPED + 2]), k, g[G_ACC_Y],
                            g[G_YAW_AUTO] + fabs(yaw_rate_ff), yaw_rate_ff, dt);
        s[S_SHAPED + 2] = wrap_pi(s[S_SHAPED + 2] + s[S_SRATE + 2] * dt);
        /* ---- quaternion attitude error -> body rates ---- */
        double hr = 0.5 * s[S_SHAPED], hp = 0.5 * s[S_SHAPED + 1], hy = 0.5 * s[S_SHAPED + 2];
        double cr = cos(hr), sr = sin(hr), cp = cos(hp), sp = sin(hp), cy = cos(hy), sy = sin(hy);
        double tw = cr * cp * cy + sr * sp * sy;
        double tx = sr * cp * cy - cr * sp * sy;
        double ty = cr * sp * cy + sr * cp * sy;
        double tz = cr * cp * sy - sr * sp * cy;
        /* e = conj(q) * q_target: the rotation from the body to the target, in body axes */
        double ew = qw * tw + qx * tx + qy * ty + qz * tz;
        double ex = qw * tx - qx * tw - qy * tz + qz * ty;
        double ey = qw * ty + qx * tz - qy * tw - qz * tx;
        double ez = qw * tz - qx * ty + qy * tx - qz * tw;
        if (ew < 0.0) {
            ex = -ex;
            ey = -ey;
            ez = -ez;
        }
        /* Euler-rate feed-forward of the shaped target, in body axes (at the target attitude). */
        double phi = s[S_SHAPED], theta = s[S_SHAPED + 1];
        double sphi = sin(phi), cphi = cos(phi), sth = sin(theta), cth = cos(theta);
        double dphi = s[S_SRATE], dth = s[S_SRATE + 1], dpsi = s[S_SRATE + 2];
        rp = 2.0 * g[G_KATT_R] * ex + dphi - sth * dpsi;
        rq = 2.0 * g[G_KATT_P] * ey + cphi * dth + sphi * cth * dpsi;
        rr = 2.0 * g[G_KATT_Y] * ez - sphi * dth + cphi * cth * dpsi;
    }
    /* ---- body-rate PID + feed-forward ---- */
    rp = clamp_abs(rp, g[G_RMAX_P]);
    rq = clamp_abs(rq, g[G_RMAX_Q]);
    rr = clamp_abs(rr, g[G_RMAX_R]);
    double ff_p, ff_q, ff_r;
    if (!override) {
        /* The shaped attitude target is already smooth (acceleration-limited): its rate goes to the
         * rate loop directly, with the flap lag compensated by the shaped acceleration. */
        ff_p = rp + g[G_FF_C1_P] * sacc_r;
        ff_q = rq + g[G_FF_C1_Q] * sacc_p;
        ff_r = rr + g[G_FF_C1_R] * sacc_y;
        s[S_REF] = rp;                                /* bumpless hand-over to a rate override */
        s[S_REF + 1] = rq;
        s[S_REF + 2] = rr;
        s[S_REFD] = s[S_REFD + 1] = s[S_REFD + 2] = 0.0;
    } else {
        /* Reference model: a rate step passes a critically damped 2nd-order filter, and the
         * feed-forward inverts the flap-body mode (p''/w^2 + 2 zeta p'/w + p = FF^-1 u): a raw step
         * through FF alone rings that lightly damped mode (zeta ~0.25), ~50 % overshoot. */
        double w2 = g[G_REF_W2], w2z = g[G_REF_2ZW];
        double acc = w2 * (rp - s[S_REF]) - w2z * s[S_REFD];
        s[S_REFD] += acc * dt;
        s[S_REF] += s[S_REFD] * dt;
        ff_p = s[S_REF] + g[G_FF_C1_P] * s[S_REFD] + g[G_FF_C2_P] * acc;
        acc = w2 * (rq - s[S_REF + 1]) - w2z * s[S_REFD + 1];
        s[S_REFD + 1] += acc * dt;
        s[S_REF + 1] += s[S_REFD + 1] * dt;
        ff_q = s[S_REF + 1] + g[G_FF_C1_Q] * s[S_REFD + 1] + g[G_FF_C2_Q] * acc;
        acc = w2 * (rr - s[S_REF + 2]) - w2z * s[S_REFD + 2];
        s[S_REFD + 2] += acc * dt;
        s[S_REF + 2] += s[S_REFD + 2] * dt;
        ff_r = s[S_REF + 2] + g[G_FF_C1_R] * s[S_REFD + 2];
        rp = s[S_REF];
        rq = s[S_REF + 1];
        rr = s[S_REF + 2];
    }
    s[S_RATE_SP] = rp;
    s[S_RATE_SP + 1] = rq;
    s[S_RATE_SP + 2] = rr;
    if (s[S_PREV_VALID] != 0.0) {
        double a = g[G_DTERM];
        double inv_dt = 1.0 / dt;
        s[S_RATE_D] += a * ((wp - s[S_PREV]) * inv_dt - s[S_RATE_D]);
        s[S_RATE_D + 1] += a * ((wq - s[S_PREV + 1]) * inv_dt - s[S_RATE_D + 1]);
        s[S_RATE_D + 2] += a * ((wr - s[S_PREV + 2]) * inv_dt - s[S_RATE_D + 2]);
    }
    s[S_PREV] = wp;
    s[S_PREV + 1] = wq;
    s[S_PREV + 2] = wr;
    s[S_PREV_VALID] = 1.0;
    double leak_step = g[G_I_LEAK] * dt;
    double leak = 1.0 - (1.0 < leak_step ? 1.0 : leak_step);
    /* While the shaped attitude target moves, its feed-forward does the work; integrating the
     * transient lag as well would wind the integrator up and overshoot the new attitude. */
    double frz = g[G_I_FREEZE];
    double u_lat = rate_pid(s, g, 0, rp - wp, ff_p, -frz <= s[S_SRATE] && s[S_SRATE] <= frz, on_ground, leak, dt);
    double u_lon = rate_pid(s, g, 1, rq - wq, ff_q, -frz <= s[S_SRATE + 1] && s[S_SRATE + 1] <= frz, on_ground,
                            leak, dt);
    /* yaw -> tail rotor, with the collective-to-yaw (torque) feed-forward */
    double dc = fabs(col - g[G_COL_ZERO]);
    double u_ped = (rate_pid(s, g, 2, rr - wr, ff_r, 1, on_ground || !spooled, leak, dt)
                    + g[G_YAW_TRIM] + g[G_COL2YAW] * dc * sqrt(dc));
    /* ---- limits, saturation flags, NaN guard ---- */
    int nan_seen = 0;
    u_lat = limit_output(s, 0, u_lat, &nan_seen);
    u_lon = limit_output(s, 1, u_lon, &nan_seen);
    u_ped = limit_output(s, 2, u_ped, &nan_seen);
    if (!(-1.0 <= col && col <= 1.0)) {
        col = col != col ? g[G_COL_LAND_MIN] : (col > 0 ? 1.0 : -1.0);
        if (col != col)
            col = 0.0;
    }
    s[S_COLLECTIVE] = col;
    s[S_OUT] = u_lat;
    s[S_OUT + 1] = u_lon;
    s[S_OUT + 2] = u_ped;
    s[S_OUT + 3] = col;
    if (nan_seen)
        recover(s);
}
