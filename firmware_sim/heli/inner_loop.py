"""The helicopter's inner loops for one cycle, compiled by numba: input shaping of the attitude
target -> quaternion attitude error -> body-rate PID with feed-forward -> cyclic and tail rotor,
plus the collective slew and its yaw feed-forward.

They run on every 400 Hz cycle; interpreted they cost a tenth of the time a lockstep cycle may
take for 20x real time. HeliController (control.py) owns the outer loops, the parameters and the
mode logic and calls inner_step() once a cycle. State and gains live in flat float64 arrays (the
indices below), so the controller can reset them and read diagnostics; the same source runs
uncompiled with NUMBA_DISABLE_JIT=1.
"""
import math

import numpy as np
from numba import njit

from ..estimator_kernel import EULER, N_STATE as N_ESTIMATE, OMEGA, Q

# state s
S_SHAPED = 0            # roll, pitch, yaw of the shaped attitude target
S_SHAPED_VALID = 3      # 0 until the target is seeded from the estimate
S_SRATE = 4             # its Euler-angle rates
S_REF = 7               # rate reference model: rate ...
S_REFD = 10             # ... and its derivative
S_RATE_D = 13           # filtered derivative of the measured rates
S_PREV = 16             # last measured rates ...
S_PREV_VALID = 19       # ... once there is one
S_INT = 20              # rate integrators
S_SAT = 23              # roll, pitch, yaw output saturation: +1 / -1 limited in that direction
S_RATE_SP = 26          # body-rate set-point (diagnostics)
N_STATE = 29

# gains g
(G_COL_SLEW, G_INPUT_K, G_ACC_R, G_ACC_P, G_ACC_Y, G_RMAX_P, G_RMAX_Q, G_RMAX_R, G_YAW_AUTO, G_KATT_R,
 G_KATT_P, G_KATT_Y, G_FF_C1_P, G_FF_C1_Q, G_FF_C1_R, G_FF_C2_P, G_FF_C2_Q, G_REF_W2, G_REF_2ZW,
 G_DTERM, G_I_LEAK, G_I_FREEZE, G_COL_ZERO, G_YAW_TRIM, G_COL2YAW, G_COL_LAND_MIN) = range(26)
G_RATE_PID = 26         # per axis (roll, pitch, yaw): P, I, D, FF, integrator limit
N_GAINS = G_RATE_PID + 15


def new_state():
    return np.zeros(N_STATE)


def gains_from_params(p, deg):
    """The gain array from the parameter table (the controller's parameter names); the D-term
    filter gain depends on dt and is set by set_dterm_gain()."""
    g = np.zeros(N_GAINS)
    w = 2.0 * math.pi * p["H_RAT_REF_HZ"]
    w_r, w_p = 2.0 * math.pi * p["H_RLL_FB_HZ"], 2.0 * math.pi * p["H_PIT_FB_HZ"]
    for index, value in (
            (G_COL_SLEW, p["H_COL_SLEW"]), (G_INPUT_K, 1.0 / p["ATC_INPUT_TC"]),
            (G_ACC_R, p["ATC_ACCEL_R_MAX"] * deg), (G_ACC_P, p["ATC_ACCEL_P_MAX"] * deg),
            (G_ACC_Y, p["ATC_ACCEL_Y_MAX"] * deg),
            (G_RMAX_P, p["MC_ROLLRATE_MAX"] * deg), (G_RMAX_Q, p["MC_PITCHRATE_MAX"] * deg),
            (G_RMAX_R, p["MC_YAWRATE_MAX"] * deg), (G_YAW_AUTO, p["MPC_YAWRAUTO_MAX"] * deg),
            (G_KATT_R, p["MC_ROLL_P"]), (G_KATT_P, p["MC_PITCH_P"]), (G_KATT_Y, p["MC_YAW_P"]),
            (G_FF_C1_P, 2.0 * p["H_RLL_FB_ZETA"] / w_r), (G_FF_C1_Q, 2.0 * p["H_PIT_FB_ZETA"] / w_p),
            (G_FF_C1_R, p["H_YAW_TAU"]), (G_FF_C2_P, 1.0 / (w_r * w_r)), (G_FF_C2_Q, 1.0 / (w_p * w_p)),
            (G_REF_W2, w * w), (G_REF_2ZW, 2.0 * w),            # critically damped reference model
            (G_I_LEAK, p["H_RAT_I_LEAK"]), (G_I_FREEZE, p["H_RAT_I_FRZ"] * deg),
            (G_COL_ZERO, p["H_COL_ZERO_THRST"]), (G_YAW_TRIM, p["H_YAW_TRIM"]), (G_COL2YAW, p["H_COL2YAW"]),
            (G_COL_LAND_MIN, p["H_COL_LAND_MIN"])):
        g[index] = value
    for axis, prefix, limit in ((0, "MC_ROLLRATE", "MC_RR_INT_LIM"), (1, "MC_PITCHRATE", "MC_PR_INT_LIM"),
                                (2, "MC_YAWRATE", "MC_YR_INT_LIM")):
        g[G_RATE_PID + 5 * axis:G_RATE_PID + 5 * axis + 5] = [
            p[prefix + "_P"], p[prefix + "_I"], p[prefix + "_D"], p[prefix + "_FF"], p[limit]]
    return g


@njit(cache=True)
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def _sqrt_rate(err, k, accel):
    """ArduPilot-style square-root controller: rate toward err, linear (gain k) near zero and
    limited so that the target can still stop at accel."""
    if accel <= 0.0:
        return k * err
    linear = accel / (k * k)
    if err > linear:
        return math.sqrt(2.0 * accel * (err - 0.5 * linear))
    if err < -linear:
        return -math.sqrt(2.0 * accel * (-err - 0.5 * linear))
    return k * err


@njit(cache=True)
def _clamp(x, lim):
    return lim if x > lim else (-lim if x < -lim else x)


@njit(cache=True)
def _shape_axis(s, axis, err, k, acc, lim, ff, dt):
    """Square-root approach of one shaped angle to its target (plus a rate feed-forward), rate- and
    acceleration-limited; sets the shaped rate and returns the shaped angular acceleration (for the
    flap-lag feed-forward). The caller advances the angle."""
    want = _clamp(_sqrt_rate(err, k, acc) + ff, lim)
    if acc > 0.0:
        dv = acc * dt
        r = s[S_SRATE + axis]
        want = r + dv if want > r + dv else (r - dv if want < r - dv else want)
    shaped_acc = (want - s[S_SRATE + axis]) / dt
    s[S_SRATE + axis] = want
    return shaped_acc


@njit(cache=True)
def _rate_pid(s, g, axis, e, ff, integrate, leak_only, leak, dt):
    """P + I + D (on the measurement, filtered) + FF for one axis; the integrator leaks on the
    ground and holds while the output is saturated in the error's direction."""
    base = G_RATE_PID + 5 * axis
    kp, ki, kd, kff, ilim = g[base], g[base + 1], g[base + 2], g[base + 3], g[base + 4]
    sat = s[S_SAT + axis]
    if leak_only:
        s[S_INT + axis] *= leak
    elif integrate and not (sat > 0 and e > 0.0 or sat < 0 and e < 0.0):
        s[S_INT + axis] = _clamp(s[S_INT + axis] + ki * e * dt, ilim)
    return kff * ff + kp * e + s[S_INT + axis] - kd * s[S_RATE_D + axis]


@njit(cache=True)
def _limit_output(s, axis, u):
    """Clamp to [-1, 1] and set the axis's saturation flag; a NaN gives (0, True)."""
    if -1.0 < u < 1.0:
        s[S_SAT + axis] = 0.0
        return u, False
    if u >= 1.0:
        s[S_SAT + axis] = 1.0
        return 1.0, False
    if u <= -1.0:
        s[S_SAT + axis] = -1.0
        return -1.0, False
    return 0.0, True


@njit(cache=True)
def inner_step(s, g, est, collective, collective_cmd, on_ground, spooled, att_roll, att_pitch, att_yaw,
               yaw_rate_ff, override, op, oq, orr, dt):
    """One inner-loop cycle on the estimate `est` (the estimator's state array, estimator_kernel's
    layout). Returns (lateral, longitudinal, pedal, collective, nan_seen): the outputs in [-1, 1];
    nan_seen asks the caller to clear its loop states (a NaN reached an output)."""
    wp, wq, wr = est[OMEGA], est[OMEGA + 1], est[OMEGA + 2]
    roll, pitch, yaw = est[EULER], est[EULER + 1], est[EULER + 2]
    qw, qx, qy, qz = est[Q], est[Q + 1], est[Q + 2], est[Q + 3]
    # Collective slew (the servo is slower still; this keeps the tail feed-forward in step).
    step = g[G_COL_SLEW] * dt
    col = collective
    col = collective_cmd if abs(collective_cmd - col) <= step else (col + step if collective_cmd > col else col - step)
    if s[S_SHAPED_VALID] == 0.0:
        s[S_SHAPED], s[S_SHAPED + 1], s[S_SHAPED + 2] = roll, pitch, yaw
        s[S_SHAPED_VALID] = 1.0
    sacc_r = sacc_p = sacc_y = 0.0
    if override:
        rp, rq, rr = op, oq, orr
        # the shaped target follows the vehicle so releasing the override is bumpless
        s[S_SHAPED], s[S_SHAPED + 1], s[S_SHAPED + 2] = roll, pitch, yaw
        s[S_SRATE] = s[S_SRATE + 1] = s[S_SRATE + 2] = 0.0
    else:
        # ---- input shaping of the attitude target (roll, pitch, yaw) ----------------------------
        k = g[G_INPUT_K]
        sacc_r = _shape_axis(s, 0, att_roll - s[S_SHAPED], k, g[G_ACC_R], g[G_RMAX_P], 0.0, dt)
        s[S_SHAPED] += s[S_SRATE] * dt
        sacc_p = _shape_axis(s, 1, att_pitch - s[S_SHAPED + 1], k, g[G_ACC_P], g[G_RMAX_Q], 0.0, dt)
        s[S_SHAPED + 1] += s[S_SRATE + 1] * dt
        # yaw (wrapped), limited to the auto yaw rate plus the feed-forward
        sacc_y = _shape_axis(s, 2, _wrap(att_yaw - s[S_SHAPED + 2]), k, g[G_ACC_Y],
                             g[G_YAW_AUTO] + abs(yaw_rate_ff), yaw_rate_ff, dt)
        s[S_SHAPED + 2] = _wrap(s[S_SHAPED + 2] + s[S_SRATE + 2] * dt)
        # ---- quaternion attitude error -> body rates ---------------------------------------------
        hr, hp, hy = 0.5 * s[S_SHAPED], 0.5 * s[S_SHAPED + 1], 0.5 * s[S_SHAPED + 2]
        cr, sr, cp, sp, cy, sy = math.cos(hr), math.sin(hr), math.cos(hp), math.sin(hp), math.cos(hy), math.sin(hy)
        tw = cr * cp * cy + sr * sp * sy
        tx = sr * cp * cy - cr * sp * sy
        ty = cr * sp * cy + sr * cp * sy
        tz = cr * cp * sy - sr * sp * cy
        # e = conj(q) * q_target: the rotation from the body to the target, in body axes
        ew = qw * tw + qx * tx + qy * ty + qz * tz
        ex = qw * tx - qx * tw - qy * tz + qz * ty
        ey = qw * ty + qx * tz - qy * tw - qz * tx
        ez = qw * tz - qx * ty + qy * tx - qz * tw
        if ew < 0.0:
            ex, ey, ez = -ex, -ey, -ez
        # Euler-rate feed-forward of the shaped target, in body axes (at the target attitude).
        phi, theta = s[S_SHAPED], s[S_SHAPED + 1]
        sphi, cphi = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(theta), math.cos(theta)
        dphi, dth, dpsi = s[S_SRATE], s[S_SRATE + 1], s[S_SRATE + 2]
        rp = 2.0 * g[G_KATT_R] * ex + dphi - sth * dpsi
        rq = 2.0 * g[G_KATT_P] * ey + cphi * dth + sphi * cth * dpsi
        rr = 2.0 * g[G_KATT_Y] * ez - sphi * dth + cphi * cth * dpsi
    # ---- body-rate PID + feed-forward -------------------------------------------------------------
    rp = _clamp(rp, g[G_RMAX_P])
    rq = _clamp(rq, g[G_RMAX_Q])
    rr = _clamp(rr, g[G_RMAX_R])
    if not override:
        # The shaped attitude target is already smooth (acceleration-limited): its rate goes to
        # the rate loop directly, with the flap lag compensated by the shaped acceleration.
        ff_p = rp + g[G_FF_C1_P] * sacc_r
        ff_q = rq + g[G_FF_C1_Q] * sacc_p
        ff_r = rr + g[G_FF_C1_R] * sacc_y
        s[S_REF], s[S_REF + 1], s[S_REF + 2] = rp, rq, rr            # bumpless hand-over to a rate override
        s[S_REFD] = s[S_REFD + 1] = s[S_REFD + 2] = 0.0
    else:
        # Reference model: a rate step passes a critically damped 2nd-order filter, and the
        # feed-forward inverts the flap-body mode (p''/w^2 + 2 zeta p'/w + p = FF^-1 u): a raw
        # step through FF alone rings that lightly damped mode (zeta ~0.25), ~50 % overshoot.
        w2, w2z = g[G_REF_W2], g[G_REF_2ZW]
        acc = w2 * (rp - s[S_REF]) - w2z * s[S_REFD]
        s[S_REFD] += acc * dt
        s[S_REF] += s[S_REFD] * dt
        ff_p = s[S_REF] + g[G_FF_C1_P] * s[S_REFD] + g[G_FF_C2_P] * acc
        acc = w2 * (rq - s[S_REF + 1]) - w2z * s[S_REFD + 1]
        s[S_REFD + 1] += acc * dt
        s[S_REF + 1] += s[S_REFD + 1] * dt
        ff_q = s[S_REF + 1] + g[G_FF_C1_Q] * s[S_REFD + 1] + g[G_FF_C2_Q] * acc
        acc = w2 * (rr - s[S_REF + 2]) - w2z * s[S_REFD + 2]
        s[S_REFD + 2] += acc * dt
        s[S_REF + 2] += s[S_REFD + 2] * dt
        ff_r = s[S_REF + 2] + g[G_FF_C1_R] * s[S_REFD + 2]
        rp, rq, rr = s[S_REF], s[S_REF + 1], s[S_REF + 2]
    s[S_RATE_SP], s[S_RATE_SP + 1], s[S_RATE_SP + 2] = rp, rq, rr
    if s[S_PREV_VALID] != 0.0:
        a = g[G_DTERM]
        inv_dt = 1.0 / dt
        s[S_RATE_D] += a * ((wp - s[S_PREV]) * inv_dt - s[S_RATE_D])
        s[S_RATE_D + 1] += a * ((wq - s[S_PREV + 1]) * inv_dt - s[S_RATE_D + 1])
        s[S_RATE_D + 2] += a * ((wr - s[S_PREV + 2]) * inv_dt - s[S_RATE_D + 2])
    s[S_PREV], s[S_PREV + 1], s[S_PREV + 2] = wp, wq, wr
    s[S_PREV_VALID] = 1.0
    leak = 1.0 - min(g[G_I_LEAK] * dt, 1.0)
    # While the shaped attitude target moves, its feed-forward does the work; integrating the
    # transient lag as well would wind the integrator up and overshoot the new attitude.
    frz = g[G_I_FREEZE]
    u_lat = _rate_pid(s, g, 0, rp - wp, ff_p, -frz <= s[S_SRATE] <= frz, on_ground, leak, dt)
    u_lon = _rate_pid(s, g, 1, rq - wq, ff_q, -frz <= s[S_SRATE + 1] <= frz, on_ground, leak, dt)
    # yaw -> tail rotor, with the collective-to-yaw (torque) feed-forward
    dc = abs(col - g[G_COL_ZERO])
    u_ped = (_rate_pid(s, g, 2, rr - wr, ff_r, True, on_ground or not spooled, leak, dt)
             + g[G_YAW_TRIM] + g[G_COL2YAW] * dc * math.sqrt(dc))
    # ---- limits, saturation flags, NaN guard ------------------------------------------------------
    u_lat, nan_lat = _limit_output(s, 0, u_lat)
    u_lon, nan_lon = _limit_output(s, 1, u_lon)
    u_ped, nan_ped = _limit_output(s, 2, u_ped)
    if not -1.0 <= col <= 1.0:
        col = g[G_COL_LAND_MIN] if col != col else (1.0 if col > 0 else -1.0)
        if col != col:
            col = 0.0
    return u_lat, u_lon, u_ped, col, nan_lat or nan_lon or nan_ped


def warm_up():
    """Compile (or load from numba's cache) now, not inside the first control cycle."""
    est = np.zeros(N_ESTIMATE)
    est[Q] = 1.0
    inner_step(new_state(), np.zeros(N_GAINS), est, 0.0, 0.0, True, False, 0.0, 0.0, 0.0, 0.0, False,
               0.0, 0.0, 0.0, 0.0025)
