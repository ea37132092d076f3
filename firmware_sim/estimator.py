"""State estimator fed by the HIL sensors, never by the plant's truth (unless SITL_EST_TRUTH=1).

- Attitude: a complementary (Mahony) filter: gyro integration, corrected by the accelerometer and
  toward magnetic north by the magnetometer, with a gyro-bias integrator. The accelerometer measures
  the specific force, which is gravity only at rest: on a rotorcraft it is the thrust, and taking it
  for gravity during an acceleration tilts the estimate toward level (and a lagging tilt estimate can
  drive a helicopter's attitude loop into divergence). So the reference it is compared with is the
  specific force predicted from the kinematic acceleration, differentiated from the GPS velocity.
- Position and velocity: a two-state Kalman filter per NED axis, predicted with the accelerometer
  rotated to NED and corrected by GPS (horizontal, and vertical blended with the barometer). GPS
  arrives late (its latency); the innovation is formed against the estimate of that moment and the
  correction applied now, which is exact for this linear filter up to the latency's own drift.
"""
import math
from collections import deque

from . import estimator_kernel as k
from .frames import LocalFrame, quat_to_euler

GPS_DELAY_S = 0.1


def _vector(first, count, as_tuple=False):
    """A property over count entries of the estimator's state array (estimator_kernel's layout)."""
    def get(self):
        values = self.s[first:first + count].tolist()
        return tuple(values) if as_tuple else values

    def put(self, values):
        self.s[first:first + count] = [float(v) for v in values]
    return property(get, put)


class Estimator:
    q = _vector(k.Q, 4)
    gyro_bias = _vector(k.BIAS, 3)
    euler = _vector(k.EULER, 3, as_tuple=True)
    omega = _vector(k.OMEGA, 3)
    pos = _vector(k.POS, 3)
    vel = _vector(k.VEL, 3)
    accel_ned = _vector(k.ACCEL_NED, 3)
    kin_accel = _vector(k.KIN_ACCEL, 3)

    def __init__(self, params):
        self.params = params.values
        self.s = k.new_state()                 # attitude, position filter (see estimator_kernel)
        self.frame: LocalFrame | None = None
        self.history = deque(maxlen=64)        # (time, [pos..., vel...]) for late GPS
        self.attitude_ok = False
        self.position_ok = False
        self.gps_fix = False
        self.last_gps_s = -math.inf
        self.eph_m = 99.0
        self.epv_m = 99.0
        self.satellites = 0
        self.baro_alt_m = 0.0
        self.baro_offset = None
        self.t = None
        self.init_samples = 0
        self.gps_blocked = False        # failure injection: the GPS driver reports nothing
        self.last_gps_vel = None            # (time, vel) of the previous fix
        k.warm_up()                         # compile (or load) now, not inside a cycle

    @property
    def cov(self):
        """Per NED axis: [P_pp, P_pv, P_vv]."""
        values = self.s[k.COV:k.COV + 9].tolist()
        return [values[0:3], values[3:6], values[6:9]]

    # --- attitude ----------------------------------------------------------------------------------
    def _mag_yaw(self, mag):
        heading, valid = k.mag_yaw(*mag, self.s[k.EULER], self.s[k.EULER + 1])
        return heading if valid else None

    def _align(self, accel, mag):
        roll = math.atan2(-accel[1], -accel[2])
        pitch = math.atan2(accel[0], math.sqrt(accel[1] ** 2 + accel[2] ** 2))
        self.euler = (roll, pitch, 0.0)
        yaw = self._mag_yaw(mag) or 0.0
        from .frames import euler_to_quat
        self.q = euler_to_quat(roll, pitch, yaw)
        self.euler = (roll, pitch, yaw)

    # --- position ---------------------------------------------------------------------------------
    def _correct(self, axis, innov_pos, innov_vel, r_pos, r_vel):
        k.correct(self.s, axis, innov_pos, innov_vel, r_pos, r_vel)

    def _gps(self, gps, now_s):
        if self.gps_blocked:
            return
        lat, lon, alt = gps.lat * 1e-7, gps.lon * 1e-7, gps.alt * 1e-3
        self.gps_fix = gps.fix_type >= 3
        self.satellites = gps.satellites_visible
        self.eph_m, self.epv_m = gps.eph / 100.0, gps.epv / 100.0
        if not self.gps_fix:
            return
        self.last_gps_s = now_s
        if self.frame is None:
            self.frame = LocalFrame(lat, lon, alt)
            self.pos = [0.0, 0.0, 0.0]
            self.vel = [gps.vn / 100.0, gps.ve / 100.0, gps.vd / 100.0]
            self.baro_offset = None
            return
        meas = self.frame.to_ned(lat, lon, alt)
        vel = (gps.vn / 100.0, gps.ve / 100.0, gps.vd / 100.0)
        self._kinematic_accel(vel, now_s)
        past = self._state_at(now_s - GPS_DELAY_S)
        r_pos_h = max(self.eph_m, 0.3) ** 2 * 0.25
        r_pos_v = max(self.epv_m, 0.5) ** 2 * 0.25
        for axis in range(3):
            r_pos = r_pos_v * 4 if axis == 2 else r_pos_h     # vertical trusts the baro more
            self._correct(axis, meas[axis] - past[0][axis], vel[axis] - past[1][axis], r_pos, 0.1 ** 2)
        self.position_ok = self.eph_m <= self.params["COM_POS_FS_EPH"]

    def _kinematic_accel(self, vel, now_s):
        """Acceleration from successive GPS velocities, smoothed (it is ~0.15 s late, which the
        attitude filter's ~1 s correction time constant tolerates)."""
        last = self.last_gps_vel
        self.last_gps_vel = (now_s, vel)
        if last is None or not 0.02 < now_s - last[0] < 0.5:
            self.kin_accel = [0.0, 0.0, 0.0]
            return
        dt = now_s - last[0]
        smoothed = self.kin_accel
        for i in range(3):
            raw = (vel[i] - last[1][i]) / dt
            smoothed[i] += 0.5 * (max(-15.0, min(15.0, raw)) - smoothed[i])
        self.kin_accel = smoothed

    def _state_at(self, t):
        """(position, velocity) the estimate had at time t (the newest before it)."""
        for ts, state in reversed(self.history):
            if ts <= t + 1e-9:
                return state[0:3], state[3:6]
        return self.pos, self.vel

    def _baro_down(self, alt_amsl):
        """The barometer's height as NED down in the local frame (NaN before there is a frame)."""
        if self.frame is None:
            return math.nan
        if self.baro_offset is None:
            self.baro_offset = alt_amsl - (self.frame.origin[2] - self.s[k.POS + 2])
        self.baro_alt_m = alt_amsl - self.baro_offset
        return self.frame.origin[2] - self.baro_alt_m

    # --- entry points ---------------------------------------------------------------------------------
    def update(self, sensor, gps, truth, now_s):
        """One estimator step per HIL_SENSOR (plus the GPS and truth messages that came with it)."""
        dt = 0.01 if self.t is None else min(max(now_s - self.t, 1e-4), 0.1)
        self.t = now_s
        params = self.params
        if params["SITL_EST_TRUTH"] and truth is not None:
            self._use_truth(truth, gps, now_s)
            return
        if self.init_samples < 5:
            self._align((sensor.xacc, sensor.yacc, sensor.zacc), (sensor.xmag, sensor.ymag, sensor.zmag))
            self.init_samples += 1
            if self.frame is not None:
                k.predict(self.s, sensor.xacc, sensor.yacc, sensor.zacc, dt)
            baro_down = self._baro_down(sensor.pressure_alt)
            if baro_down == baro_down:
                self._correct(2, baro_down - self.s[k.POS + 2], 0.0, k.BARO_VARIANCE_M2, k.NO_MEASUREMENT)
        else:
            kp = params["ATT_W_ACC"]
            k.sensor_cycle(self.s, sensor.xgyro, sensor.ygyro, sensor.zgyro, sensor.xacc, sensor.yacc, sensor.zacc,
                           sensor.xmag, sensor.ymag, sensor.zmag, kp, params["ATT_W_GYRO_BIAS"],
                           params["ATT_W_MAG"] / max(kp, 1e-3), dt, self._baro_down(sensor.pressure_alt))
            self.attitude_ok = True
        if gps is not None:
            self._gps(gps, now_s)
        if now_s - self.last_gps_s > 1.0:
            self.position_ok = False
        self.history.append((now_s, self.s[k.POS:k.VEL + 3].tolist()))

    def _use_truth(self, truth, gps, now_s):
        lat, lon, alt = truth.lat * 1e-7, truth.lon * 1e-7, truth.alt * 1e-3
        if self.frame is None:
            self.frame = LocalFrame(lat, lon, alt)
        self.q = list(truth.attitude_quaternion)
        self.euler = quat_to_euler(self.q)
        self.omega = [truth.rollspeed, truth.pitchspeed, truth.yawspeed]
        self.pos = list(self.frame.to_ned(lat, lon, alt))
        self.vel = [truth.vx / 100.0, truth.vy / 100.0, truth.vz / 100.0]
        self.attitude_ok = self.position_ok = self.gps_fix = True
        self.eph_m, self.epv_m, self.satellites = 0.1, 0.1, 20
        self.last_gps_s = now_s

    # --- derived -----------------------------------------------------------------------------------
    def geodetic(self):
        if self.frame is None:
            return None
        return self.frame.to_geodetic(*self.pos)
