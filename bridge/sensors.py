"""Sensor models: truth -> what the autopilot's drivers would read (reference 10.4).

Every model draws from its own seeded normal stream, a fixed number of draws each sample, so a run
is reproducible bit for bit for a given seed. The IMU, magnetometer and barometer are plain C
(bridge/plants/c/imu.c) on a state array laid out here (I_*) and a coop_rng stream, so an
autopilot hosting its vehicle samples them through c_imu(); the GPS and the camera stay Python.
"""
import ctypes
import math
import random
from collections import deque
from dataclasses import dataclass

import numpy as np

from .plants import clib
from .plants.state import TruthState

# Earth field at the University of Denver (WMM, 2025), NED gauss: declination ~7.6 deg E,
# inclination ~65 deg, total ~0.515 G.
EARTH_FIELD_NED_GAUSS = (0.2155, 0.0288, 0.4668)


@dataclass
class SensorNoise:
    gyro_noise_rad_s: float = 0.002          # per sample (0.008 deg/s/sqrt(Hz) at 100-400 Hz)
    gyro_bias_rad_s: float = 0.003           # turn-on bias sigma (~0.2 deg/s)
    accel_noise_m_s2: float = 0.03           # per sample (~200 ug/sqrt(Hz))
    accel_bias_m_s2: float = 0.02
    mag_noise_gauss: float = 0.003
    baro_noise_m: float = 0.1
    baro_drift_m_s: float = 0.1 / 60.0       # 0.1 m/min random walk scale
    gps_rate_hz: float = 10.0
    gps_delay_s: float = 0.1
    gps_markov_sigma_m: float = 0.3          # slow, correlated error (first-order Gauss-Markov)
    gps_markov_tau_s: float = 60.0
    gps_white_m: float = 0.05
    gps_vel_noise_m_s: float = 0.05
    gps_vertical_factor: float = 1.5

    @classmethod
    def preset(cls, name: str) -> "SensorNoise":
        if name == "default":
            return cls()
        if name == "rtk":
            return cls(gps_markov_sigma_m=0.01, gps_white_m=0.01, gps_vel_noise_m_s=0.02)
        if name == "truth":
            return cls(gyro_noise_rad_s=0, gyro_bias_rad_s=0, accel_noise_m_s2=0, accel_bias_m_s2=0,
                       mag_noise_gauss=0, baro_noise_m=0, baro_drift_m_s=0, gps_delay_s=0,
                       gps_markov_sigma_m=0, gps_white_m=0, gps_vel_noise_m_s=0)
        raise ValueError(f"unknown sensor noise preset {name!r} (default, rtk, truth)")


def rotate_ned_to_body(q, v):
    """v_body = R(q)^T v_ned for a body->NED quaternion (w, x, y, z)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * cross(-q_vec, v); v' = v + w t + cross(-q_vec, t)
    tx = 2.0 * (-y * vz + z * vy)
    ty = 2.0 * (-z * vx + x * vz)
    tz = 2.0 * (-x * vy + y * vx)
    return (vx + w * tx + (-y * tz + z * ty),
            vy + w * ty + (-z * tx + x * tz),
            vz + w * tz + (-x * ty + y * tx))


def isa_pressure_hpa(alt_amsl_m: float) -> float:
    return 1013.25 * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


class NormalStream:
    """Standard normal draws from numpy's seeded generator, a block at a time (the GPS's: a draw
    from a block costs a tenth of a random.gauss call)."""

    BLOCK = 4096

    def __init__(self, seed: int):
        self._generator = np.random.default_rng(seed)
        self._block = []
        self._next = 0

    def take(self, n: int) -> list:
        i = self._next
        if i + n > len(self._block):
            self._block, i = self._generator.standard_normal(self.BLOCK).tolist(), 0
        self._next = i + n
        return self._block[i:i + n]


# The IMU's state, s (imu.c's I_*): noise sigmas, turn-on biases, the baro's drift, constants.
(I_ACCEL_NOISE, I_GYRO_NOISE, I_MAG_NOISE, I_BARO_NOISE, I_BARO_DRIFT,        # white noise, drift scale
 I_GYRO_BIAS_SIGMA, I_ACCEL_BIAS_SIGMA) = range(7)
I_GYRO_BIAS, I_ACCEL_BIAS = 7, 10      # 3 each, body axes
I_BARO_OFFSET, I_HOME_ALT = 13, 14     # the drift's random walk [m]; home's AMSL altitude [m]
I_FIELD_NED, I_TEMPERATURE, I_N = 15, 18, 19
TEMPERATURE_C = 20.0
# plantlib.h's COOP_T_* entries the IMU reads (quaternion, body rates and specific force follow
# each other from T_QW), COOP_TRUTH_N, and COOP_SENSE_N.
T_PD, T_QW, T_FX, TRUTH_N, SENSE_N = 2, 6, 13, 20, 12


class CoopImu(ctypes.Structure):
    """plantlib.h's coop_imu."""
    _fields_ = [("s", clib.c_double_p), ("rng", clib.c_uint64_p)]


_imu_p = ctypes.POINTER(CoopImu)
_imu_turn_on = clib.declare("coop_imu_turn_on", None, _imu_p)
_imu_sample = clib.declare("coop_imu_sample", None, _imu_p, clib.c_double_p, ctypes.c_double, clib.c_double_p)


def _check_layout():
    sizes = (ctypes.c_int * 3)()
    clib.declare("coop_imu_layout", None, ctypes.POINTER(ctypes.c_int))(sizes)
    expected = (I_N, TRUTH_N, SENSE_N)
    if tuple(sizes) != expected:
        raise ImportError(f"bridge/plants/c/imu.c's layout {tuple(sizes)} is not sensors.py's {expected}: "
                          "rebuild the plant library (make install)")


_check_layout()


class SensorSuite:
    """IMU, magnetometer, barometer every step; GPS at its own rate with latency."""

    def __init__(self, frame, seed: int, noise: SensorNoise | None = None):
        self.frame = frame              # geodesy.LocalFrame at the world's home
        self.home = frame.origin
        self._s = np.zeros(I_N)
        self._s[I_HOME_ALT] = self.home[2]
        self._s[I_FIELD_NED:I_FIELD_NED + 3] = EARTH_FIELD_NED_GAUSS
        self._s[I_TEMPERATURE] = TEMPERATURE_C
        self.noise = noise or SensorNoise()
        self._rng = clib.new_rng(seed)
        self._bind()
        _imu_turn_on(self._c_ptr)
        self.normals = NormalStream(seed)           # the GPS's
        self.gps_markov = [0.0, 0.0, 0.0]
        self.gps_queue = deque()
        self.next_gps_s = 0.0
        self.gps_enabled = True

    def _bind(self):
        """The C views of the suite's arrays (rebuilt for a copy, never copied)."""
        self._c = CoopImu(clib.doubles(self._s), clib.words(self._rng))
        self._c_ptr = ctypes.pointer(self._c)
        self._sv = (ctypes.c_double * I_N).from_address(self._s.ctypes.data)
        self._truth_in = (ctypes.c_double * TRUTH_N)()      # imu()'s truth, from a TruthState
        self._sample = np.zeros(SENSE_N)
        self._sample_ptr = clib.doubles(self._sample)
        self._truth_seen, self._truth_seen_ptr = None, None  # imu_array()'s last truth array

    _BOUND = (      # what _bind makes: left out of a copy or a pickle, made anew for it
        "_c", "_c_ptr", "_sv", "_truth_in", "_sample", "_sample_ptr", "_truth_seen", "_truth_seen_ptr")

    def __getstate__(self):
        return {name: value for name, value in self.__dict__.items() if name not in self._BOUND}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._bind()

    @property
    def noise(self) -> SensorNoise:
        return self._noise

    @noise.setter
    def noise(self, noise: SensorNoise):
        """New sigmas from now on (the turn-on biases stay as drawn)."""
        self._noise = n = noise
        s = self._s
        s[I_ACCEL_NOISE], s[I_GYRO_NOISE], s[I_MAG_NOISE] = n.accel_noise_m_s2, n.gyro_noise_rad_s, n.mag_noise_gauss
        s[I_BARO_NOISE], s[I_BARO_DRIFT] = n.baro_noise_m, n.baro_drift_m_s
        s[I_GYRO_BIAS_SIGMA], s[I_ACCEL_BIAS_SIGMA] = n.gyro_bias_rad_s, n.accel_bias_m_s2

    @property
    def gyro_bias(self) -> list:
        return self._sv[I_GYRO_BIAS:I_GYRO_BIAS + 3]

    @gyro_bias.setter
    def gyro_bias(self, bias):
        self._sv[I_GYRO_BIAS:I_GYRO_BIAS + 3] = list(bias)

    @property
    def accel_bias(self) -> list:
        return self._sv[I_ACCEL_BIAS:I_ACCEL_BIAS + 3]

    @accel_bias.setter
    def accel_bias(self, bias):
        self._sv[I_ACCEL_BIAS:I_ACCEL_BIAS + 3] = list(bias)

    @property
    def baro_offset_m(self) -> float:
        return self._sv[I_BARO_OFFSET]

    @baro_offset_m.setter
    def baro_offset_m(self, offset_m: float):
        self._sv[I_BARO_OFFSET] = offset_m

    def imu(self, truth: TruthState, dt: float):
        """(accel xyz, gyro xyz, mag xyz, abs_pressure_hpa, pressure_alt_m, temperature_c)."""
        t = self._truth_in
        t[T_PD] = truth.pos_ned_m[2]
        t[T_QW:T_FX + 3] = [*truth.quat_wxyz, *truth.omega_body_rad_s, *truth.specific_force_body_m_s2]
        _imu_sample(self._c_ptr, t, dt, self._sample_ptr)
        a = self._sample.tolist()
        return a[0:3], a[3:6], a[6:9], a[9], a[10], a[11]

    def imu_array(self, truth_array: np.ndarray, dt: float) -> np.ndarray:
        """The same sample from a plantlib.h truth array (COOP_TRUTH_N values), as COOP_SENSE_N
        values in one array that the next call overwrites."""
        if truth_array is not self._truth_seen:
            if len(truth_array) < TRUTH_N:
                raise ValueError(f"a truth array has {TRUTH_N} values, not {len(truth_array)}")
            self._truth_seen_ptr = clib.doubles(truth_array)
            self._truth_seen = truth_array
        _imu_sample(self._c_ptr, self._truth_seen_ptr, dt, self._sample_ptr)
        return self._sample

    def c_imu(self):
        """A ctypes pointer to this suite's coop_imu (valid while the suite lives)."""
        return self._c_ptr

    def gps_due(self, now_s: float) -> bool:
        """Whether gps(now_s) has anything to do (a sample to take or a fix to deliver)."""
        return now_s + 1e-9 >= self.next_gps_s or bool(self.gps_queue) and self.gps_queue[0][0] <= now_s + 1e-9

    def gps_next_s(self) -> float:
        """When gps() next has something to do."""
        queue = self.gps_queue
        return min(self.next_gps_s, queue[0][0]) if queue else self.next_gps_s

    def gps(self, truth: TruthState, now_s: float):
        """A GPS fix that becomes available now (after its latency), or None between fixes."""
        n = self.noise
        if now_s + 1e-9 >= self.next_gps_s:
            self.next_gps_s += 1.0 / n.gps_rate_hz
            self.gps_queue.append((now_s + n.gps_delay_s, self._sample_gps(truth)))
        if self.gps_queue and self.gps_queue[0][0] <= now_s + 1e-9:
            fix = self.gps_queue.popleft()[1]
            return fix if self.gps_enabled else None
        return None

    def _sample_gps(self, truth: TruthState):
        n = self.noise
        z = self.normals.take(9)
        dt = 1.0 / n.gps_rate_hz
        decay = math.exp(-dt / n.gps_markov_tau_s)
        drive = math.sqrt(1 - decay * decay)
        pos = []
        for i in range(3):
            scale = n.gps_vertical_factor if i == 2 else 1.0
            self.gps_markov[i] = decay * self.gps_markov[i] + drive * z[i] * n.gps_markov_sigma_m * scale
            pos.append(truth.pos_ned_m[i] + self.gps_markov[i] + z[3 + i] * n.gps_white_m * scale)
        vel = [truth.vel_ned_m_s[i] + z[6 + i] * n.gps_vel_noise_m_s for i in range(3)]
        lat, lon, alt = self.frame.to_geodetic(*pos)
        return {"lat_deg": lat, "lon_deg": lon, "alt_m": alt, "vel_ned": vel,
                "eph_m": max(0.3, 2 * n.gps_markov_sigma_m), "epv_m": max(0.5, 3 * n.gps_markov_sigma_m),
                "satellites": 14}


@dataclass
class CameraNoise:
    rate_hz: float = 20.0
    delay_s: float = 0.04          # reference 10.4: 20-50 ms
    range_sigma_frac: float = 0.015
    angle_sigma_rad: float = math.radians(0.3)
    half_fov_rad: float = math.radians(30.0)
    max_range_m: float = 25.0


class LandingCamera:
    """A downward camera that sees the landing pad: relative position with noise, latency and
    field-of-view dropout, reported as LANDING_TARGET (offset from the vehicle to the pad, NED)."""

    def __init__(self, seed, noise: CameraNoise | None = None):
        self.noise = noise or CameraNoise()
        self.rng = random.Random(seed)
        self.queue = deque()
        self.next_s = 0.0

    def due(self, now_s) -> bool:
        """Whether sample(now_s) has anything to do (a frame to take or a detection to deliver)."""
        return now_s + 1e-9 >= self.next_s or bool(self.queue) and self.queue[0][0] <= now_s + 1e-9

    def next_s_due(self) -> float:
        """When sample() next has something to do."""
        queue = self.queue
        return min(self.next_s, queue[0][0]) if queue else self.next_s

    def sample(self, truth: TruthState, pad_ned, now_s):
        """A detection that becomes available now, or None (pad_ned None: no pad anywhere near)."""
        n = self.noise
        if now_s + 1e-9 >= self.next_s:
            self.next_s += 1.0 / n.rate_hz
            seen = self._detect(truth, pad_ned) if pad_ned is not None else None
            if seen is not None:
                self.queue.append((now_s + n.delay_s, seen))
        if self.queue and self.queue[0][0] <= now_s + 1e-9:
            return self.queue.popleft()[1]
        return None

    def _detect(self, truth, pad_ned):
        n, g = self.noise, self.rng.gauss
        rel = [pad_ned[i] - truth.pos_ned_m[i] for i in range(3)]
        dist = math.sqrt(sum(v * v for v in rel))
        if dist < 1e-3 or dist > n.max_range_m:
            return None
        body = rotate_ned_to_body(truth.quat_wxyz, rel)
        if body[2] <= 0 or math.atan2(math.hypot(body[0], body[1]), body[2]) > n.half_fov_rad:
            return None
        angle_x = math.atan2(body[1], body[2]) + g(0, n.angle_sigma_rad)   # right of the optical axis
        angle_y = math.atan2(body[0], body[2]) + g(0, n.angle_sigma_rad)   # ahead of it
        measured = dist * (1 + g(0, n.range_sigma_frac))
        # Back to a relative position from the noisy angles and range (what a vision pipeline reports).
        bz = measured / math.sqrt(1 + math.tan(angle_x) ** 2 + math.tan(angle_y) ** 2)
        bx, by = bz * math.tan(angle_y), bz * math.tan(angle_x)
        w, x, y, z = truth.quat_wxyz
        ned = rotate_ned_to_body((w, -x, -y, -z), (bx, by, bz))       # body -> NED with the conjugate
        return {"angle_x": angle_x, "angle_y": angle_y, "distance": measured, "offset_ned": ned}
