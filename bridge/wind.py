"""Wind at the vehicle: mean wind with an altitude profile, Dryden turbulence and "1 - cos" gusts.

Reference: /work/shared/reference/vehicle-dynamics.md section 10.1 (MIL-F-8785C low-altitude Dryden form) and 2.5.

Turbulence
----------
Intensities and scale lengths follow MIL-F-8785C for h < 1000 ft (h in feet):

    L_w = h,  L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4

with W20 = 15 / 30 / 45 kt for light / moderate / severe turbulence, h clamped to [10, 1000] ft, and the
convection (frozen-turbulence) speed V = max(|V_air|, |W_mean|, 1 m/s).

The forming filters' time constants are T = L / V.  Each component is generated as a *unit-variance*
process whose sampled autocorrelation is exactly that of the continuous Dryden filter at the step
times ("exact discretisation": the discrete covariance recursion is integrated in closed form, not
Tustin/ZOH-approximated), and is then scaled by sigma:

    longitudinal  H_u ~ 1 / (1 + T s)                 R_u(xi) = sigma_u^2 exp(-xi / L_u)
    lateral/vert. H_v ~ (1 + sqrt(3) T s) / (1 + T s)^2   R_v(xi) = sigma_v^2 (1 - xi / (2 L_v)) exp(-xi / L_v)

The second-order filter is realised in scaled companion coordinates z (z1 = a^2 x1, z2 = a x2, a = 1/T)
whose stationary covariance is I/4 for every T, so T may change from step to step (altitude, airspeed)
without disturbing the process variance.  Output y = z1 + sqrt(3) z2 has unit variance.

Axes: u along the mean-wind direction (downwind), v to the right of it, w down.  The direction comes
from ``dir_from_deg`` even when the mean speed is zero, so the axes are always defined.

Mean-wind profile
-----------------
``profile="log"`` (default): W(h) = W_ref ln(h / z0) / ln(h_ref / z0) with h_ref = 10 m (standard
anemometer height) and z0 = 0.03 m (open, flat terrain); the reference gives "a logarithmic law"
without its constants, these are the usual meteorological ones.  W = 0 below z0.
``profile="uniform"``: the same speed at every height.

Gusts
-----
Each gust is a full "1 - cos" pulse: g(t) = peak * (1 - cos(2 pi (t - start) / duration)) / 2 for
start <= t <= start + duration, so it peaks at mid-duration.  Hold a plateau with ``hold_s``: the
rise takes duration/2, then it holds for hold_s, then falls in duration/2.  At most MAX_GUSTS per wind.

Implementation
--------------
The arithmetic is C (bridge/plants/c/wind.c, ``coop_wind_step``), so a helicopter stepped in C gets
its wind with no Python per step; ``Wind`` keeps the interface and owns two arrays the C code works
on: ``rng`` (the seeded stream, plantlib's coop_rng) and ``w`` (float64, the W_* layout below):
parameters, the filters' coefficients and the (dt, V, h) they were computed for, the filter state,
the last turbulence sample, and the gust table (plantlib.h's COOP_GUST_* columns).
"""
from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import numpy as np

from bridge.plants import clib

FT_PER_M = 1.0 / 0.3048
KT_TO_M_S = 1852.0 / 3600.0
# MIL-F-8785C low-altitude wind speed at 20 ft for each turbulence level (section 10.1).
W20_KT = {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}

# w: the layout bridge/plants/c/wind.c works on
(W_DOWN_N, W_DOWN_E,                   # downwind unit vector (NED)
 W_SPEED, W_UNIFORM, W_LOG_GAIN, W_Z0,
 W_TURBULENT, W_W20_KT,
 W_TIME,
 W_STEPS_TO_CHECK,                     # steps until V and h are compared with the key again
 W_HAVE_KEY, W_KEY_DT, W_KEY_V, W_KEY_H,   # (dt, V, h) the coefficients were computed for
 W_COEF) = range(15)                   # sigma_u, sigma_w, rho_u, gain_u, v's and w's second_order_coefficients
W_STATE = W_COEF + 18                  # unit-variance filter states: u, and (z1, z2) of v and of w
W_UVW = W_STATE + 5                    # last turbulence sample in wind axes
W_N_GUSTS = W_UVW + 3
W_GUSTS = W_N_GUSTS + 1                # MAX_GUSTS rows of GUST_N
GUST_START, GUST_DURATION, GUST_HOLD, GUST_PEAK_N, GUST_PEAK_E, GUST_PEAK_D = range(6)
GUST_N = 6
MAX_GUSTS = 16
W_N = W_GUSTS + MAX_GUSTS * GUST_N

_c_double, _c_double_p = ctypes.c_double, clib.c_double_p
_wind_step = clib.declare("coop_wind_step", None, _c_double_p, clib.c_uint64_p, _c_double, _c_double, _c_double,
                          _c_double_p)
_gust = clib.declare("coop_wind_gust", None, _c_double_p, _c_double, _c_double_p)
_mean_speed = clib.declare("coop_wind_mean_speed", _c_double, _c_double_p, _c_double)
_dryden = clib.declare("coop_wind_dryden", None, _c_double, _c_double, _c_double_p)
_second_order = clib.declare("coop_wind_second_order", None, _c_double, _c_double_p)


def _check_layout():
    sizes = (ctypes.c_int * 4)()
    clib.declare("coop_wind_layout", None, ctypes.POINTER(ctypes.c_int))(sizes)
    if tuple(sizes) != (W_N, W_COEF, W_STATE, W_GUSTS):
        raise ImportError(f"bridge/plants/c/wind.c's layout {tuple(sizes)} is not wind.py's "
                          f"{(W_N, W_COEF, W_STATE, W_GUSTS)}: rebuild the plant library (make install)")


_check_layout()


@dataclass(frozen=True)
class Gust:
    """A discrete "1 - cos" gust added to the wind, in NED (m/s)."""
    start_s: float
    duration_s: float
    peak_ned_m_s: tuple = (0.0, 0.0, 0.0)
    hold_s: float = 0.0

    def row(self) -> list:
        """Its row of the gust table (GUST_* columns)."""
        n, e, d = self.peak_ned_m_s
        return [self.start_s, self.duration_s, self.hold_s, n, e, d]

    def velocity(self, t_s: float) -> tuple:
        out = (_c_double * 3)()
        _gust((_c_double * GUST_N)(*self.row()), t_s, out)
        return tuple(out)


def _as_gust(spec) -> Gust:
    if isinstance(spec, Gust):
        return spec
    if isinstance(spec, dict):
        return Gust(float(spec["start_s"]), float(spec["duration_s"]),
                    tuple(float(x) for x in spec.get("peak_ned_m_s", (0.0, 0.0, 0.0))),
                    float(spec.get("hold_s", 0.0)))
    start, duration, peak, *rest = spec
    return Gust(float(start), float(duration), tuple(float(x) for x in peak),
                float(rest[0]) if rest else 0.0)


def dryden_sigma_and_scale(turbulence: str, alt_agl_m: float) -> tuple:
    """(sigma_u, sigma_w, L_u, L_w) in m/s and m for MIL-F-8785C low altitude; sigma_v = sigma_u, L_v = L_u."""
    out = (_c_double * 4)()
    _dryden(W20_KT[turbulence], alt_agl_m, out)
    return tuple(out)


def second_order_coefficients(eps: float) -> tuple:
    """(f11, f12, f21, f22, l11, l21, l22): transition and noise factor of the scaled transverse filter,
    eps = dt / T (the noise factor is the Cholesky factor of the exact one-step covariance)."""
    out = (_c_double * 7)()
    _second_order(eps, out)
    return tuple(out)


def _fixed(name):
    return property(lambda self: self._parameters[name], doc="fixed at construction")


class Wind:
    """Wind seen by one vehicle; ``step`` once per physics step with that vehicle's altitude and airspeed.

    One instance per vehicle: the turbulence is a property of the air the vehicle flies through.
    """

    def __init__(self, speed_m_s: float = 0.0, dir_from_deg: float = 0.0, turbulence: str = "none",
                 seed: int = 0, gusts=(), profile: str = "log", reference_height_m: float = 10.0,
                 roughness_length_m: float = 0.03):
        if turbulence not in W20_KT:
            raise ValueError(f"turbulence must be one of {sorted(W20_KT)}, got {turbulence!r}")
        if profile not in ("log", "uniform"):
            raise ValueError(f"profile must be 'log' or 'uniform', got {profile!r}")
        gusts = tuple(_as_gust(g) for g in gusts)
        if len(gusts) > MAX_GUSTS:
            raise ValueError(f"at most {MAX_GUSTS} gusts per wind, got {len(gusts)}")
        self._parameters = {
            "speed_m_s": float(speed_m_s), "dir_from_deg": float(dir_from_deg), "turbulence": turbulence,
            "profile": profile, "reference_height_m": float(reference_height_m),
            "roughness_length_m": float(roughness_length_m), "gusts": gusts}
        w = self.w = np.zeros(W_N)
        self.rng = clib.new_rng(seed)
        # Downwind unit vector (the air moves *toward* dir_from + 180 deg) and its right-hand normal.
        psi = math.radians(self.dir_from_deg)
        w[W_DOWN_N], w[W_DOWN_E] = -math.cos(psi), -math.sin(psi)
        w[W_SPEED] = self.speed_m_s
        w[W_UNIFORM] = profile == "uniform"
        w[W_LOG_GAIN] = self.speed_m_s / math.log(self.reference_height_m / self.roughness_length_m)
        w[W_Z0] = self.roughness_length_m
        w[W_TURBULENT] = turbulence != "none"
        w[W_W20_KT] = W20_KT[turbulence]
        # Unit-variance turbulence states, drawn from their stationary distribution (no warm-up):
        # longitudinal u, and (z1, z2) with covariance I/4 for each of v and w.
        rng = clib.words(self.rng)
        w[W_STATE:W_STATE + 5] = [clib.rng_normal(rng)] + [0.5 * clib.rng_normal(rng) for _ in range(4)]
        w[W_N_GUSTS] = len(gusts)
        for i, gust in enumerate(gusts):
            w[W_GUSTS + i * GUST_N:W_GUSTS + (i + 1) * GUST_N] = gust.row()
        self._bind()

    speed_m_s = _fixed("speed_m_s")
    dir_from_deg = _fixed("dir_from_deg")
    turbulence = _fixed("turbulence")
    profile = _fixed("profile")
    reference_height_m = _fixed("reference_height_m")
    roughness_length_m = _fixed("roughness_length_m")
    gusts = _fixed("gusts")

    def _bind(self) -> None:
        self._w_ptr, self._rng_ptr = clib.doubles(self.w), clib.words(self.rng)
        self._out = (_c_double * 3)()

    def __getstate__(self):
        """For copy and pickle: the arrays, without the ctypes objects that point into them."""
        state = self.__dict__.copy()
        for name in ("_w_ptr", "_rng_ptr", "_out"):
            del state[name]
        return state

    def __setstate__(self, state) -> None:
        self.__dict__.update(state)
        self._bind()

    @property
    def time_s(self) -> float:
        return float(self.w[W_TIME])

    @property
    def turbulence_uvw_m_s(self) -> tuple:
        """The last turbulence sample in wind axes (u downwind, v right of it, w down), m/s."""
        return tuple(self.w[W_UVW:W_UVW + 3].tolist())

    def mean_speed_at(self, alt_agl_m: float) -> float:
        return _mean_speed(self._w_ptr, alt_agl_m)

    def mean_ned(self, alt_agl_m: float) -> tuple:
        speed = self.mean_speed_at(alt_agl_m)
        return (speed * self.w[W_DOWN_N].item(), speed * self.w[W_DOWN_E].item(), 0.0)

    def step(self, dt: float, alt_agl_m: float, airspeed_m_s: float) -> tuple:
        """Advance by dt and return the wind velocity (north, east, down) in m/s at the vehicle."""
        out = self._out
        _wind_step(self._w_ptr, self._rng_ptr, dt, alt_agl_m, airspeed_m_s, out)
        return (out[0], out[1], out[2])
