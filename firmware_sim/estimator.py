"""State estimator fed by the vehicle's sensors, never by the plant's truth (unless SITL_EST_TRUTH=1).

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
- GPS innovation check (EKF2's): a fix whose horizontal position innovation is beyond EKF2_GPS_P_GATE
  standard deviations of its innovation variance is not fused (its velocity still is), and is counted;
  after GPS_RESET_AFTER_S of nothing but rejected fixes the horizontal position resets to the GPS, as
  EKF2 does when its GPS fusion has failed that long. A GPS that jumps does not drag the estimate.

The per-sample arithmetic (alignment, attitude filter, prediction, barometer, history) is compiled
(firmware_sim/c/estimator.c) and runs for every sensor sample; this class keeps the GPS handling,
the frame and the flags, which run at the GPS and outer-loop rates.
"""
import math

import numpy as np

from . import kernels as k
from .frames import LocalFrame, quat_to_euler

GPS_RESET_AFTER_S = 7.0         # EKF2's reset_timeout_max: rejected this long, the GPS is believed
GPS_WRONG_OFFSET_M = 50.0       # an injected wrong GPS reports fixes this far north of the truth


def _vector(first, count, as_tuple=False):
    """A property over count entries of the estimator's state array (kernels.h's layout), read
    from a list copy of the array made once after each change (the outer layer reads the estimate
    dozens of times a cycle; a numpy slice costs ten times a list slice)."""
    def get(self):
        view = self._view or self._refresh_view()
        values = view[first:first + count]
        return tuple(values) if as_tuple else values

    def put(self, values):
        self.s[first:first + count] = [float(v) for v in values]
        self._view = None
    return property(get, put)


def _flag(index):
    def put(self, value):
        self.s[index] = 1.0 if value else 0.0
        self._view = None
    return property(lambda self: bool((self._view or self._refresh_view())[index]), put)


class Estimator:
    q = _vector(k.EST_Q, 4)
    gyro_bias = _vector(k.EST_BIAS, 3)
    euler = _vector(k.EST_EULER, 3, as_tuple=True)
    omega = _vector(k.EST_OMEGA, 3)
    pos = _vector(k.EST_POS, 3)
    vel = _vector(k.EST_VEL, 3)
    accel_ned = _vector(k.EST_ACCEL_NED, 3)
    kin_accel = _vector(k.EST_KIN_ACCEL, 3)
    attitude_ok = _flag(k.EST_ATTITUDE_OK)

    def __init__(self, params):
        self.params = params.values
        listeners = getattr(params, "listeners", None)
        if listeners is not None:
            listeners.append(lambda name, value: self.refresh_params())
        self.s = np.zeros(k.EST_N)             # the compiled filters' state (kernels.h)
        self.s[k.EST_Q] = 1.0
        for axis in range(3):
            self.s[k.EST_COV + 3 * axis:k.EST_COV + 3 * axis + 3] = (4.0, 0.0, 1.0)
        self.s[[k.EST_T, k.EST_ORIGIN_ALT, k.EST_BARO_OFFSET]] = math.nan
        self.s[k.EST_HIST_HEAD] = k.EST_HIST_LEN - 1
        self.hist = np.zeros((k.EST_HIST_LEN, k.EST_HIST_ROW))   # (t, pos, vel) for late GPS
        self.filter_params = np.zeros(k.EP_N)
        self.sample = np.zeros(k.SENSE_N)
        self._pos_vel = np.zeros(6)
        self._innov = np.zeros(2)           # the last GPS fix's horizontal innovation (estimator.c)
        self.ptr = k.pointer(self.s)
        self.hist_ptr = k.pointer(self.hist)
        self.params_ptr = k.pointer(self.filter_params)
        self.sample_ptr = k.pointer(self.sample)
        self._pos_vel_ptr = k.pointer(self._pos_vel)
        self._innov_ptr = k.pointer(self._innov)
        self._view = None                   # self.s as a list, until the state changes (see _vector)
        self.frame: LocalFrame | None = None
        self.position_ok = False
        self.gps_fix = False
        self.last_gps_s = -math.inf
        self.eph_m = 99.0
        self.epv_m = 99.0
        self.satellites = 0
        self.gps_blocked = False        # failure injection: the GPS driver reports nothing
        self.gps_wrong = False          # failure injection: its fixes are GPS_WRONG_OFFSET_M off
        self.gps_rejected_since = None  # sim time of the first of the rejected fixes in a row
        self.gps_rejections = 0         # fixes the innovation check rejected, in all
        self.on_event = None            # callable(text, severity) for what the GCS should hear
        self.last_gps_vel = None            # (time, vel) of the previous fix
        self.truth_origin = None            # SITL_EST_TRUTH in-process: the frame's origin in the plant's NED
        self.refresh_params()

    def __deepcopy__(self, memo):
        """A copy with its own arrays and pointers to them (tests fork a flight in mid-air)."""
        import copy
        clone = copy.copy(self)
        memo[id(self)] = clone
        for name in ("s", "hist", "filter_params", "sample", "_pos_vel", "_innov"):
            setattr(clone, name, getattr(self, name).copy())
        clone._view = None
        for name, array in (("ptr", "s"), ("hist_ptr", "hist"), ("params_ptr", "filter_params"),
                            ("sample_ptr", "sample"), ("_pos_vel_ptr", "_pos_vel"), ("_innov_ptr", "_innov")):
            setattr(clone, name, k.pointer(getattr(clone, array)))
        clone.frame = copy.deepcopy(self.frame, memo)
        clone.params = copy.deepcopy(self.params, memo)
        return clone

    def _refresh_view(self):
        self._view = self.s.tolist()
        return self._view

    def changed(self):
        """The compiled code has changed the state (cycles.py calls it after a run of cycles)."""
        self._view = None

    @property
    def cov(self):
        """Per NED axis: [P_pp, P_pv, P_vv]."""
        values = self.s[k.EST_COV:k.EST_COV + 9].tolist()
        return [values[0:3], values[3:6], values[6:9]]

    @property
    def baro_alt_m(self):
        return (self._view or self._refresh_view())[k.EST_BARO_ALT]

    @property
    def t(self):
        t = float(self.s[k.EST_T])
        return None if t != t else t

    # --- entry points ---------------------------------------------------------------------------------
    def refresh_params(self):
        """The attitude filter's gains from the parameter table (again whenever a parameter changes)."""
        p, fp = self.params, self.filter_params
        kp = p["ATT_W_ACC"]
        fp[k.EP_KP], fp[k.EP_KI], fp[k.EP_W_MAG] = kp, p["ATT_W_GYRO_BIAS"], p["ATT_W_MAG"] / max(kp, 1e-3)

    def update(self, sensor, gps, truth, now_s):
        """One estimator step per HIL_SENSOR message (plus the GPS and truth messages that came with it)."""
        if self.params["SITL_EST_TRUTH"] and truth is not None:
            self._use_truth(truth, gps, now_s)
            return
        m = self.sample
        m[:] = (sensor.xacc, sensor.yacc, sensor.zacc, sensor.xgyro, sensor.ygyro, sensor.zgyro,
                sensor.xmag, sensor.ymag, sensor.zmag, sensor.abs_pressure, sensor.pressure_alt, sensor.temperature)
        k.est_sample(self.ptr, self.hist_ptr, self.params_ptr, self.sample_ptr, now_s)
        self._view = None
        self.after_samples(gps, now_s)

    def after_samples(self, gps, now_s):
        """What follows the compiled samples up to now_s: the GPS fix that arrived (if any) and the
        position timeout. The newest history entry then holds the corrected estimate, as if the fix
        had been applied inside that sample."""
        if gps is not None:
            self._gps(gps, now_s)
            k.est_history_refresh(self.ptr, self.hist_ptr)
        if now_s - self.last_gps_s > 1.0:
            if self.position_ok:
                self.kin_accel = [0.0, 0.0, 0.0]     # nothing measures it now: assume unaccelerated
                self.last_gps_vel = None
            self.position_ok = False

    # --- position ---------------------------------------------------------------------------------
    def _correct(self, axis, innov_pos, innov_vel, r_pos, r_vel):
        k.est_correct(self.ptr, axis, innov_pos, innov_vel, r_pos, r_vel)
        self._view = None

    def _start_frame(self, lat, lon, alt):
        self.frame = LocalFrame(lat, lon, alt)
        self.s[k.EST_ORIGIN_ALT] = alt
        self.s[k.EST_BARO_OFFSET] = math.nan            # the barometer re-anchors to the new frame
        self._view = None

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
            self._start_frame(lat, lon, alt)
            self.pos = [0.0, 0.0, 0.0]
            self.vel = [gps.vn / 100.0, gps.ve / 100.0, gps.vd / 100.0]
            return
        north, east, down = self.frame.to_ned(lat, lon, alt)
        if self.gps_wrong:
            north += GPS_WRONG_OFFSET_M
        vel = (gps.vn / 100.0, gps.ve / 100.0, gps.vd / 100.0)
        self._kinematic_accel(vel, now_s)
        gate, since = self.params["EKF2_GPS_P_GATE"], self.gps_rejected_since
        reset = since is not None and now_s - since >= GPS_RESET_AFTER_S
        fused = k.est_gps(self.ptr, self.hist_ptr, north, east, down, *vel, self.eph_m, self.epv_m, gate, now_s,
                          reset, self._innov_ptr)
        self._view = None
        self._gps_gate_verdict(fused, reset, now_s, gate)
        self.position_ok = self.eph_m <= self.params["COM_POS_FS_EPH"]

    def _gps_gate_verdict(self, fused, reset, now_s, gate):
        """EKF2's innovation consistency check (applied in estimator.c): counted, said, and after
        GPS_RESET_AFTER_S of rejections the position was reset to the fix."""
        if fused:
            if self.gps_rejected_since is not None:
                self.gps_rejected_since = None
                self._event("GPS position accepted again", 6)
            return
        self.gps_rejections += 1
        if self.gps_rejected_since is None:
            self.gps_rejected_since = now_s
            innov = self._innov
            self._event(f"GPS position rejected: innovation {math.hypot(innov[0], innov[1]):.0f} m beyond "
                        f"EKF2_GPS_P_GATE ({gate:g} SD)", 4)
        elif reset:
            self.gps_rejected_since = None
            self._event(f"Estimator position reset to GPS after {GPS_RESET_AFTER_S:g} s of rejected fixes", 4)

    def _event(self, text, severity):
        if self.on_event is not None:
            self.on_event(text, severity)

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
        k.est_state_at(self.ptr, self.hist_ptr, t, self._pos_vel_ptr)
        values = self._pos_vel.tolist()
        return values[0:3], values[3:6]

    # --- the truth (SITL_EST_TRUTH=1, debugging only) --------------------------------------------------
    def _use_truth(self, truth, gps, now_s):
        """From HIL_STATE_QUATERNION on the plant link."""
        lat, lon, alt = truth.lat * 1e-7, truth.lon * 1e-7, truth.alt * 1e-3
        if self.frame is None:
            self._start_frame(lat, lon, alt)
        self.q = list(truth.attitude_quaternion)
        self.euler = quat_to_euler(self.q)
        self.omega = [truth.rollspeed, truth.pitchspeed, truth.yawspeed]
        self.pos = list(self.frame.to_ned(lat, lon, alt))
        self.vel = [truth.vx / 100.0, truth.vy / 100.0, truth.vz / 100.0]
        self._truth_flags(now_s)

    def start_truth(self, geodetic, ned):
        """SITL_EST_TRUTH with a plant in this process: the frame at the truth's first position
        (geodetic, and ned in the plant's frame); the compiled loop then copies the truth."""
        self._start_frame(*geodetic)
        self.truth_origin = np.array(ned, dtype=float)
        self.truth_origin_ptr = k.pointer(self.truth_origin)

    def _truth_flags(self, now_s):
        self.attitude_ok = self.position_ok = self.gps_fix = True
        self.eph_m, self.epv_m, self.satellites = 0.1, 0.1, 20
        self.last_gps_s = now_s

    # --- derived -----------------------------------------------------------------------------------
    def geodetic(self):
        if self.frame is None:
            return None
        return self.frame.to_geodetic(*self.pos)
