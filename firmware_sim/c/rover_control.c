/* The skid-steer rover's loops for one 50 Hz cycle (firmware_sim/rover/control.py describes them):
 * pure pursuit on the track, a speed loop and a heading -> yaw-rate loop in forces with the
 * identified model as feed-forward, and the mixer to the four thrusters. Python's min/max and
 * float modulo are reproduced where they decide (NaN handling, ties). */
#include <math.h>

#include "kernels.h"
#include "pymath.h"

static double norm2(double x, double y) { return sqrt(x * x + y * y); }

/* firmware_sim/control/pid.py's Pid.update with kd = 0 and no output limit. */
static double pi_update(double *s, int base, double kp, double ki, double i_max, double error, double dt,
                        double feed_forward, int freeze)
{
    double prev = s[base + 1];
    double derivative = (prev != prev || dt <= 0) ? 0.0 : (error - prev) / dt;
    s[base + 1] = error;
    double unclamped = feed_forward + kp * error + s[base] + 0.0 * derivative;
    double out = py_max(-INFINITY, py_min(INFINITY, unclamped));
    int saturated = out != unclamped;
    s[base + 2] = saturated;
    if (!freeze && !(saturated && ((error > 0) == (unclamped > 0))))
        s[base] = py_max(-i_max, py_min(i_max, s[base] + ki * error * dt));
    return out;
}

static void reset(double *s)
{
    s[R_SPEED_INT] = s[R_YAW_INT] = 0.0;
    s[R_SPEED_PREV] = s[R_YAW_PREV] = NAN;
    s[R_SPEED_RAMP] = s[R_YAW_RATE_RAMP] = 0.0;
    s[R_HOLD_YAW] = s[R_FINAL_HEADING] = NAN;
}

static void off(double *out) { out[0] = out[1] = out[2] = out[3] = 0.0; }

/* Slow down ahead of a pass-through corner: the sharper the turn, the slower. */
static double corner_speed(const double *g, const double *sp, double un, double ue, double along_to_go,
                           double cruise)
{
    double nn = sp[RSP_NEXT_N] - sp[RSP_TARGET_N], ne = sp[RSP_NEXT_E] - sp[RSP_TARGET_E];
    double next_len = norm2(nn, ne);
    if (next_len < 0.1)
        return cruise;
    double turn = acos(py_max(-1.0, py_min(1.0, (un * nn + ue * ne) / next_len)));
    double corner = py_max(0.4, cruise * pow(cos(turn / 2), 2));
    return sqrt(corner * corner + 2 * 0.8 * g[RG_DECEL_LIM] * py_max(along_to_go, 0.0));
}

/* Desired heading and speed to follow origin -> target (pure pursuit on the line). */
static void track(double *s, const double *g, const double *sp, const double *pos, double speed,
                  double *heading_out, double *speed_out)
{
    double tn = sp[RSP_TARGET_N], te = sp[RSP_TARGET_E];
    double on = sp[RSP_ORIGIN_VALID] != 0.0 ? sp[RSP_ORIGIN_N] : pos[0];
    double oe = sp[RSP_ORIGIN_VALID] != 0.0 ? sp[RSP_ORIGIN_E] : pos[1];
    double dn = tn - on, de = te - oe;
    double length = norm2(dn, de);
    double to_go = norm2(tn - pos[0], te - pos[1]);
    double heading, along_to_go, un = 0.0, ue = 0.0;
    if (length < 0.5) {
        /* No usable track (a target right next to the start): aim at the target itself. */
        heading = atan2(te - pos[1], tn - pos[0]);
        s[R_CROSS_TRACK] = 0.0;
        along_to_go = to_go;
    } else {
        un = dn / length;
        ue = de / length;
        double rn = pos[0] - on, re = pos[1] - oe;
        s[R_ALONG_TRACK] = rn * un + re * ue;
        s[R_CROSS_TRACK] = -rn * ue + re * un;                 /* + = right of the track */
        along_to_go = length - s[R_ALONG_TRACK];
        double lookahead = py_min(py_max(g[RG_LOOKAHD_GAIN] * fabs(speed), g[RG_LOOKAHD_MIN]), g[RG_LOOKAHD_MAX]);
        heading = atan2(ue, un) - atan2(s[R_CROSS_TRACK], lookahead);
    }
    double speed_sp = py_min(sp[RSP_SPEED], g[RG_SPEED_LIM]);
    int stop = sp[RSP_STOP] != 0.0;
    if (!stop && sp[RSP_NEXT_VALID] != 0.0 && length >= 0.5)
        speed_sp = py_min(speed_sp, corner_speed(g, sp, un, ue, along_to_go, speed_sp));
    if (stop) {
        /* Close to a stop target the heading is frozen along the track: re-aiming at a point half
         * a metre away would make a vehicle that cannot pivot circle around it. */
        if (to_go < 1.0 && s[R_FINAL_HEADING] == s[R_FINAL_HEADING])
            heading = s[R_FINAL_HEADING];
        else if (to_go < 1.0)
            s[R_FINAL_HEADING] = heading;
        /* Arrive at rest: v^2 = 2 a d with a margin, and a floor so the last centimetres close. */
        speed_sp = py_min(speed_sp, sqrt(2 * 0.8 * g[RG_DECEL_LIM] * py_max(along_to_go, 0.0)) + 0.05);
        if (along_to_go < 0.03)
            speed_sp = 0.0;
    }
    if (to_go >= 1.0)
        s[R_FINAL_HEADING] = NAN;
    *heading_out = heading;
    *speed_out = speed_sp;
}

static double speed_loop(double *s, const double *g, double speed_sp, double speed, double dt)
{
    double step_up = g[RG_ACCEL_LIM] * dt, step_down = g[RG_DECEL_LIM] * dt;
    double ramp = s[R_SPEED_RAMP];
    ramp = speed_sp > ramp ? py_min(speed_sp, ramp + step_up) : py_max(speed_sp, ramp - step_down);
    s[R_SPEED_RAMP] = ramp;
    double accel_ff = 0.0;
    if (speed_sp > ramp + 1e-6)
        accel_ff = g[RG_ACCEL_LIM];
    else if (speed_sp < ramp - 1e-6)
        accel_ff = -g[RG_DECEL_LIM];
    /* While the ramp moves, its feed-forward does the work: integrating its lag would overshoot. */
    double accel = pi_update(s, R_SPEED_INT, g[RG_SPEED_P], g[RG_SPEED_I], 2.0, ramp - speed, dt, accel_ff,
                             accel_ff != 0.0);
    double friction = (ramp > 0.01 || speed > 0.01) ? g[RG_DRAG_MU] * g[RG_MASS] * GRAVITY : 0.0;
    return g[RG_MASS] * accel + friction;
}

static double yaw_loop(double *s, const double *g, double heading_err, double yaw_rate, double dt)
{
    double rate_lim = g[RG_YAW_RATE_LIM_DEG] * DEG, acc_lim = g[RG_YAW_ACCEL_LIM_DEG] * DEG;
    /* Rate that can still stop at the target heading: sqrt(2 a |err|) (no overshoot). */
    double rate_sp = g[RG_YAW_P] * heading_err;
    rate_sp = py_max(-rate_lim, py_min(rate_lim, rate_sp));
    double stop_rate = sqrt(2 * acc_lim * fabs(heading_err));
    rate_sp = py_max(-stop_rate, py_min(stop_rate, rate_sp));
    double step = acc_lim * dt, ramp = s[R_YAW_RATE_RAMP];
    ramp = py_max(ramp - step, py_min(ramp + step, rate_sp));
    s[R_YAW_RATE_RAMP] = ramp;
    double yaw_accel = pi_update(s, R_YAW_INT, g[RG_YAW_RATE_P], g[RG_YAW_RATE_I], 10.0, ramp - yaw_rate, dt, 0.0, 0);
    double resist = g[RG_DRAG_MU] * g[RG_MASS] * GRAVITY * g[RG_WHEELBASE] / 2;
    return g[RG_YAW_INERTIA] * yaw_accel + resist * tanh(ramp / 0.05);
}

/* Thruster command for a force, through the thrust curve, the back-EMF roll-off and the deadband. */
static double thrust_to_u(const double *g, double force_n, double side_speed)
{
    double sign = force_n >= 0 ? 1.0 : -1.0;
    if (sign < 0 && g[RG_REVERSIBLE] == 0.0)
        return 0.0;
    double a = g[RG_THR_A], b = g[RG_THR_B], c = g[RG_THR_C];
    double full = 4 * (a + b + c);
    double friction = g[RG_DRAG_MU] * g[RG_MASS] * GRAVITY;
    double v_noload = g[RG_TOP_SPEED] / py_max(1.0 - friction / full, 0.05);
    double rolloff = py_max(0.2, 1.0 - fabs(side_speed) / v_noload);
    double f = fabs(force_n) / rolloff;
    if (f <= 0.5 * c)
        return 0.0;
    double u = a > 0 ? (-b + sqrt(b * b + 4 * a * py_max(f - c, 0.0))) / (2 * a) : (f - c) / b;
    return sign * py_min(py_max(u, 0.021), 1.0);
}

void coop_rover_control(double *s, const double *g, const double *est, const double *sp, double dt, double *out)
{
    double yaw = est[EST_EULER + 2];
    double speed = est[EST_VEL] * cos(yaw) + est[EST_VEL + 1] * sin(yaw);
    double yaw_rate = est[EST_OMEGA + 2];
    int kind = (int)sp[RSP_KIND];
    int reversible = g[RG_REVERSIBLE] != 0.0;
    if (kind == RSP_IDLE) {
        reset(s);
        off(out);
        return;
    }
    if (kind == RSP_MANUAL) {
        double lo = reversible ? -1.0 : 0.0, throttle = sp[RSP_THROTTLE], steer = sp[RSP_STEER];
        out[0] = out[1] = py_max(lo, py_min(1.0, throttle + steer));
        out[2] = out[3] = py_max(lo, py_min(1.0, throttle - steer));
        return;
    }
    double heading_sp = NAN, speed_sp = 0.0;
    if (kind == RSP_TRACK && sp[RSP_TARGET_VALID] != 0.0) {
        track(s, g, sp, est + EST_POS, speed, &heading_sp, &speed_sp);
    } else if (kind == RSP_VELOCITY && sp[RSP_VEL_VALID] != 0.0) {
        double vn = sp[RSP_VEL_N], ve = sp[RSP_VEL_E];
        speed_sp = py_min(norm2(vn, ve), g[RG_SPEED_LIM]);
        if (speed_sp > 0.05)
            heading_sp = atan2(ve, vn);
    } else if (kind == RSP_HOLD && sp[RSP_YAW_VALID] != 0.0 && reversible) {
        heading_sp = sp[RSP_YAW];            /* only a reversible vehicle can turn on the spot */
    }
    if (heading_sp != heading_sp) {
        if (s[R_HOLD_YAW] != s[R_HOLD_YAW])
            s[R_HOLD_YAW] = yaw;
        heading_sp = s[R_HOLD_YAW];
    } else {
        s[R_HOLD_YAW] = heading_sp;
    }
    double heading_err = wrap_pi(heading_sp - yaw);
    if (speed_sp <= 0.0 && (fabs(heading_err) < 5 * DEG || !reversible)) {
        /* Stopping: no thrust at all; Coulomb friction brakes at ~5 m/s^2 and then holds. */
        reset(s);
        s[R_HOLD_YAW] = heading_sp;
        off(out);
        return;
    }
    /* Turn first, drive later: a skid-steer vehicle turns on a tight arc at walking speed. */
    if (fabs(heading_err) > g[RG_TRANS_DRV_TRN_DEG] * DEG)
        speed_sp = py_min(speed_sp, 0.4);
    else
        speed_sp *= py_max(0.25, cos(heading_err));
    double force = speed_loop(s, g, speed_sp, speed, dt);
    double moment = yaw_loop(s, g, heading_err, yaw_rate, dt);
    double half_track = g[RG_WHEEL_TRACK] / 2;
    double left = force / 2 + moment / (2 * half_track);
    double right = force / 2 - moment / (2 * half_track);
    out[0] = out[1] = thrust_to_u(g, left / 2, speed);
    out[2] = out[3] = thrust_to_u(g, right / 2, speed);
}
