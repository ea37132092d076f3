"""The estimator's per-cycle arithmetic, compiled by numba: the complementary (Mahony) attitude
filter, the position/velocity Kalman filter's prediction, and its correction by one measurement.

It runs on every sensor cycle (400 Hz on the helicopter), where the interpreted version was about
a tenth of a lockstep cycle's budget. The state lives in one float64 array (the indices below);
Estimator (estimator.py) exposes it as lists and keeps the slower logic (alignment, GPS handling,
frames) in Python. The same source runs uncompiled with NUMBA_DISABLE_JIT=1.
"""
import math

import numpy as np
from numba import njit

GRAVITY = 9.80665
MAG_DECLINATION_RAD = math.radians(7.6)     # Denver; the bridge's field model uses the same

Q = 0              # attitude quaternion w, x, y, z (body -> NED)
BIAS = 4           # gyro bias estimate
EULER = 7          # roll, pitch, yaw of Q
OMEGA = 10         # bias-corrected body rates
POS = 13           # NED position ...
VEL = 16           # ... and velocity
COV = 19           # per axis (n, e, d): P_pp, P_pv, P_vv
ACCEL_NED = 28     # specific force rotated to NED plus gravity: the kinematic acceleration
KIN_ACCEL = 31     # NED acceleration from successive GPS velocities (attitude filter reference)
N_STATE = 34
BARO_VARIANCE_M2 = 0.2 ** 2
NO_MEASUREMENT = 1e6     # a variance that makes a measurement count for nothing


def new_state():
    s = np.zeros(N_STATE)
    s[Q] = 1.0
    for axis in range(3):
        s[COV + 3 * axis:COV + 3 * axis + 3] = (4.0, 0.0, 1.0)
    return s


@njit(cache=True)
def mag_yaw(mx_body, my_body, mz_body, roll, pitch):
    """(heading from the magnetometer, tilt-compensated, true north; False when the field is
    too weak to tell)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    mx = mx_body * cp + my_body * sr * sp + mz_body * cr * sp
    my = my_body * cr - mz_body * sr
    if mx * mx + my * my < 1e-6:
        return 0.0, False
    return math.atan2(-my, mx) + MAG_DECLINATION_RAD, True


@njit(cache=True)
def _mahony(s, gx, gy, gz, ax, ay, az, mx, my, mz, kp, ki, w_mag, dt):
    """Advance the quaternion and the gyro bias by one gyro sample, corrected toward the predicted
    gravity direction (g minus the kinematic acceleration) and magnetic north."""
    w, x, y, z = s[Q], s[Q + 1], s[Q + 2], s[Q + 3]
    ex = ey = ez = 0.0
    norm_a = math.sqrt(ax * ax + ay * ay + az * az)
    if 0.5 * GRAVITY < norm_a < 1.5 * GRAVITY:
        # Predicted direction of -(specific force) = g - a_kinematic, NED, rotated into body.
        gn, ge, gd = -s[KIN_ACCEL], -s[KIN_ACCEL + 1], GRAVITY - s[KIN_ACCEL + 2]
        gnorm = math.sqrt(gn * gn + ge * ge + gd * gd)
        gn, ge, gd = gn / gnorm, ge / gnorm, gd / gnorm
        vx = (1 - 2 * (y * y + z * z)) * gn + 2 * (x * y + w * z) * ge + 2 * (x * z - w * y) * gd
        vy = 2 * (x * y - w * z) * gn + (1 - 2 * (x * x + z * z)) * ge + 2 * (y * z + w * x) * gd
        vz = 2 * (x * z + w * y) * gn + 2 * (y * z - w * x) * ge + (1 - 2 * (x * x + y * y)) * gd
        sx, sy, sz = -ax / norm_a, -ay / norm_a, -az / norm_a
        ex, ey, ez = sy * vz - sz * vy, sz * vx - sx * vz, sx * vy - sy * vx
    heading, valid = mag_yaw(mx, my, mz, s[EULER], s[EULER + 1])
    if valid:
        yaw_err = math.atan2(math.sin(heading - s[EULER + 2]), math.cos(heading - s[EULER + 2]))
        # Yaw error about NED down, expressed in body axes (third row of R).
        ex += 2 * (x * z - w * y) * yaw_err * w_mag
        ey += 2 * (y * z + w * x) * yaw_err * w_mag
        ez += (w * w - x * x - y * y + z * z) * yaw_err * w_mag
    s[BIAS] -= ki * ex * dt
    s[BIAS + 1] -= ki * ey * dt
    s[BIAS + 2] -= ki * ez * dt
    p, q, r = gx - s[BIAS], gy - s[BIAS + 1], gz - s[BIAS + 2]
    s[OMEGA], s[OMEGA + 1], s[OMEGA + 2] = p, q, r
    cx, cy, cz = p + kp * ex, q + kp * ey, r + kp * ez
    hdt = 0.5 * dt
    w, x, y, z = (w + hdt * (-x * cx - y * cy - z * cz), x + hdt * (w * cx + y * cz - z * cy),
                  y + hdt * (w * cy - x * cz + z * cx), z + hdt * (w * cz + x * cy - y * cx))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    s[Q], s[Q + 1], s[Q + 2], s[Q + 3] = w, x, y, z
    s[EULER] = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s[EULER + 1] = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    s[EULER + 2] = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@njit(cache=True)
def predict(s, ax, ay, az, dt):
    """Dead-reckon position and velocity with the specific force rotated to NED (plus gravity)."""
    w, x, y, z = s[Q], s[Q + 1], s[Q + 2], s[Q + 3]
    an = (1 - 2 * (y * y + z * z)) * ax + 2 * (x * y - w * z) * ay + 2 * (x * z + w * y) * az
    ae = 2 * (x * y + w * z) * ax + (1 - 2 * (x * x + z * z)) * ay + 2 * (y * z - w * x) * az
    ad = 2 * (x * z - w * y) * ax + 2 * (y * z + w * x) * ay + (1 - 2 * (x * x + y * y)) * az + GRAVITY
    s[ACCEL_NED], s[ACCEL_NED + 1], s[ACCEL_NED + 2] = an, ae, ad
    q_acc = (0.5 * dt) ** 2
    qv = 0.35 ** 2 * dt       # accel noise + attitude error as velocity random walk
    half_dt2 = 0.5 * dt * dt
    for i in range(3):
        a = an if i == 0 else (ae if i == 1 else ad)
        s[POS + i] += s[VEL + i] * dt + a * half_dt2
        s[VEL + i] += a * dt
        c = COV + 3 * i
        pp, pv, vv = s[c], s[c + 1], s[c + 2]
        s[c], s[c + 1], s[c + 2] = pp + 2 * dt * pv + dt * dt * vv + q_acc, pv + dt * vv, vv + qv


@njit(cache=True)
def sensor_cycle(s, gx, gy, gz, ax, ay, az, mx, my, mz, kp, ki, w_mag, dt, baro_down):
    """One sensor cycle: the attitude filter, then (once there is a local frame, i.e. baro_down is
    not NaN) the prediction and the barometer's correction of the height (baro_down: its NED down)."""
    _mahony(s, gx, gy, gz, ax, ay, az, mx, my, mz, kp, ki, w_mag, dt)
    if baro_down == baro_down:
        predict(s, ax, ay, az, dt)
        correct(s, 2, baro_down - s[POS + 2], 0.0, BARO_VARIANCE_M2, NO_MEASUREMENT)


@njit(cache=True)
def correct(s, axis, innov_pos, innov_vel, r_pos, r_vel):
    """Kalman update of one axis by a position and then a velocity measurement (innovations and
    their variances); r_vel huge means no velocity measurement."""
    c = COV + 3 * axis
    pp, pv, vv = s[c], s[c + 1], s[c + 2]
    # Position measurement.
    sv = pp + r_pos
    kp, kv = pp / sv, pv / sv
    s[POS + axis] += kp * innov_pos
    s[VEL + axis] += kv * innov_pos
    pp, pv, vv = (1 - kp) * pp, (1 - kp) * pv, vv - kv * pv
    innov_vel -= kv * innov_pos
    # Velocity measurement.
    sv = vv + r_vel
    kp, kv = pv / sv, vv / sv
    s[POS + axis] += kp * innov_vel
    s[VEL + axis] += kv * innov_vel
    s[c], s[c + 1], s[c + 2] = pp - kp * pv, pv - kp * vv, (1 - kv) * vv


def warm_up():
    """Compile (or load from numba's cache) now, not inside the first control cycle."""
    s = new_state()
    sensor_cycle(s, 0.0, 0.0, 0.0, 0.0, 0.0, -GRAVITY, 0.2, 0.0, 0.4, 0.1, 0.0, 0.0, 0.0025, 0.0)
    correct(s, 2, 0.0, 0.0, BARO_VARIANCE_M2, NO_MEASUREMENT)
