"""One step of the estimator's complementary (Mahony) attitude filter, compiled by numba.

It runs on every sensor cycle (400 Hz on the helicopter), where the interpreted version was a
tenth of a lockstep cycle's budget. Plain floats in and out, so the estimator keeps its own state
as Python lists; the same source runs uncompiled with NUMBA_DISABLE_JIT=1.
"""
import math

from numba import njit

GRAVITY = 9.80665
MAG_DECLINATION_RAD = math.radians(7.6)     # Denver; the bridge's field model uses the same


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
def mahony_step(w, x, y, z, b0, b1, b2, roll, pitch, yaw, gx, gy, gz, ax, ay, az, mx, my, mz,
                kin_n, kin_e, kin_d, kp, ki, w_mag, dt):
    """Advance q = (w, x, y, z) and the gyro bias by one gyro sample, corrected toward the
    predicted gravity direction (g minus the kinematic acceleration) and magnetic north.
    Returns (w, x, y, z, bias x3, bias-corrected rates x3, roll, pitch, yaw)."""
    ex = ey = ez = 0.0
    norm_a = math.sqrt(ax * ax + ay * ay + az * az)
    if 0.5 * GRAVITY < norm_a < 1.5 * GRAVITY:
        # Predicted direction of -(specific force) = g - a_kinematic, NED, rotated into body.
        gn, ge, gd = -kin_n, -kin_e, GRAVITY - kin_d
        gnorm = math.sqrt(gn * gn + ge * ge + gd * gd)
        gn, ge, gd = gn / gnorm, ge / gnorm, gd / gnorm
        vx = (1 - 2 * (y * y + z * z)) * gn + 2 * (x * y + w * z) * ge + 2 * (x * z - w * y) * gd
        vy = 2 * (x * y - w * z) * gn + (1 - 2 * (x * x + z * z)) * ge + 2 * (y * z + w * x) * gd
        vz = 2 * (x * z + w * y) * gn + 2 * (y * z - w * x) * ge + (1 - 2 * (x * x + y * y)) * gd
        sx, sy, sz = -ax / norm_a, -ay / norm_a, -az / norm_a
        ex, ey, ez = sy * vz - sz * vy, sz * vx - sx * vz, sx * vy - sy * vx
    heading, valid = mag_yaw(mx, my, mz, roll, pitch)
    if valid:
        yaw_err = math.atan2(math.sin(heading - yaw), math.cos(heading - yaw))
        # Yaw error about NED down, expressed in body axes (third row of R).
        ex += 2 * (x * z - w * y) * yaw_err * w_mag
        ey += 2 * (y * z + w * x) * yaw_err * w_mag
        ez += (w * w - x * x - y * y + z * z) * yaw_err * w_mag
    b0 -= ki * ex * dt
    b1 -= ki * ey * dt
    b2 -= ki * ez * dt
    p, q, r = gx - b0, gy - b1, gz - b2
    cx, cy, cz = p + kp * ex, q + kp * ey, r + kp * ez
    hdt = 0.5 * dt
    w, x, y, z = (w + hdt * (-x * cx - y * cy - z * cz), x + hdt * (w * cx + y * cz - z * cy),
                  y + hdt * (w * cy - x * cz + z * cx), z + hdt * (w * cz + x * cy - y * cx))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return w, x, y, z, b0, b1, b2, p, q, r, roll, pitch, yaw


def warm_up_attitude_filter():
    """Compile (or load from numba's cache) now, not inside the first control cycle."""
    mahony_step(1.0, *[0.0] * 14, -GRAVITY, 1.0, *[0.0] * 5, 0.1, 0.0, 0.0, 0.0025)
