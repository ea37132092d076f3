"""Sensor models: truth -> what the autopilot's drivers would read (reference 10.4).

Every model draws from one seeded normal stream per vehicle, a fixed number of draws each sample,
so a run is reproducible bit for bit for a given seed.
"""
import math
import random
from collections import deque
from dataclasses import dataclass

import numpy as np

from .plants.state import GRAVITY_M_S2, TruthState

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
    """Standard normal draws from numpy's seeded generator, a block at a time: the IMU takes eleven
    a sample at 400 Hz, and a draw from a block costs a tenth of a random.gauss call."""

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


class SensorSuite:
    """IMU, magnetometer, barometer every step; GPS at its own rate with latency."""

    def __init__(self, frame, seed: int, noise: SensorNoise | None = None):
        self.frame = frame              # geodesy.LocalFrame at the world's home
        self.home = frame.origin
        self.noise = noise or SensorNoise()
        self.normals = NormalStream(seed)
        n = self.noise
        z = self.normals.take(6)
        self.gyro_bias = [z[i] * n.gyro_bias_rad_s for i in range(3)]
        self.accel_bias = [z[3 + i] * n.accel_bias_m_s2 for i in range(3)]
        self.baro_offset_m = 0.0
        self.gps_markov = [0.0, 0.0, 0.0]
        self.gps_queue = deque()
        self.next_gps_s = 0.0
        self.gps_enabled = True

    def imu(self, truth: TruthState, dt: float):
        """(accel xyz, gyro xyz, mag xyz, abs_pressure_hpa, pressure_alt_m, temperature_c)."""
        n = self.noise
        z = self.normals.take(11)
        f, w, ab, gb = truth.specific_force_body_m_s2, truth.omega_body_rad_s, self.accel_bias, self.gyro_bias
        sa, sg, sm = n.accel_noise_m_s2, n.gyro_noise_rad_s, n.mag_noise_gauss
        accel = [f[0] + ab[0] + z[0] * sa, f[1] + ab[1] + z[1] * sa, f[2] + ab[2] + z[2] * sa]
        gyro = [w[0] + gb[0] + z[3] * sg, w[1] + gb[1] + z[4] * sg, w[2] + gb[2] + z[5] * sg]
        mb = rotate_ned_to_body(truth.quat_wxyz, EARTH_FIELD_NED_GAUSS)
        mag = [mb[0] + z[6] * sm, mb[1] + z[7] * sm, mb[2] + z[8] * sm]
        self.baro_offset_m += z[9] * n.baro_drift_m_s * math.sqrt(dt)
        alt_amsl = self.home[2] - truth.pos_ned_m[2] + self.baro_offset_m + z[10] * n.baro_noise_m
        return accel, gyro, mag, isa_pressure_hpa(alt_amsl), alt_amsl, 20.0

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

    def sample(self, truth: TruthState, pad_ned, now_s):
        """A detection that becomes available now, or None."""
        n = self.noise
        if now_s + 1e-9 >= self.next_s:
            self.next_s += 1.0 / n.rate_hz
            seen = self._detect(truth, pad_ned)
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
