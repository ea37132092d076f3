"""Skid-steer UGV plant: the paper's theoretical model with the resolutions of
reference/vehicle-dynamics.md sections 3 and 6.4.

Resolutions of the paper's ambiguities (also in README "Vehicles"):
- c = 0.44 m is the HALF-track (lateral lever arm): the kinematics psi_dot = r(wL - wR)/(2c) and the
  torque c(F_L - F_R) are then consistent. I_z = m(a^2 + (2c)^2)/12 = 1.04 kg m^2.
- Thrusters 1, 2 are the left side and 3, 4 the right side (DESIGN section 3, actuator channels 0..3).
  The paper's torque sign is written for the opposite numbering; we keep its physics, not its labels:
  yaw is positive (NED, turning right) when the left side pushes harder.
- No reverse thrust by default (u in [0, 1], as in the paper); `reversible=True` allows u in [-1, 1].
- The 5 m/s top speed comes from a back-EMF roll-off, F_avail = F (1 - |v_side|/v_0). The reference's
  v_0 = 5 m/s would, with 60 N of Coulomb drag, stop the vehicle at 2.97 m/s; so v_0 is derived instead
  from the top speed: full thrust minus roll-off equals the drag at 5 m/s, v_0 = 5 / (1 - D/(4 F(1)))
  = 8.42 m/s. The consequence: "u = 0.418 holds speed" is exact only at low speed.
- Coulomb drag mu m g / 4 per wheel is applied with stiction (a side at rest stays at rest while its drive
  force is below the friction limit), solved as a small complementarity problem each step so it never
  chatters; a lateral-skid yaw resistance M_r = mu m g a / 2 opposes turning.

The dynamics are plain C (bridge/plants/c/ugv.c) on two arrays this module lays out: the state S_*
and the constants K_* (from UgvParams, read once when the plant is built). UgvPlant is their owner
and Python face; an autopilot hosting the vehicle steps the same arrays through c_plant().
"""
import ctypes
import math
from dataclasses import dataclass

import numpy as np

from . import clib
from .state import GRAVITY_M_S2, TruthState


@dataclass
class UgvParams:
    mass_kg: float = 12.247            # paper Table I
    half_track_m: float = 0.44         # paper's c, read as half-track (ref. 3.1)
    wheelbase_m: float = 0.49          # paper's a
    wheel_radius_m: float = 0.073152   # paper's r
    drag_coeff: float = 0.5            # paper's mu (tyre drag coefficient)
    thrust_a: float = 5.5              # F = a u^2 + b u + c  [N], paper
    thrust_b: float = 30.0
    thrust_c: float = 1.52
    deadband_u: float = 0.02           # below this a thruster is off (ref. 6.4)
    reversible: bool = False           # paper: no reverse (ref. 3.2)
    top_speed_m_s: float = 5.0         # paper's observed maximum (ref. 3.3)
    motor_lag_s: float = 0.05          # first-order motor lag [tune to hardware] (ref. 6.4)
    yaw_resist_rate_rad_s: float = 0.05  # smoothing rate of the skid-resistance moment (tanh)
    # Landing deck (the helicopter's pad) rigidly mounted on the body.
    deck_height_m: float = 0.45        # pad surface above ground
    deck_length_m: float = 1.0         # along body x
    deck_width_m: float = 1.0          # along body y
    deck_offset_x_m: float = 0.0       # pad centre ahead of the CG
    # Battery: 6S LiPo, 10 Ah (not in the paper; realistic for a 12 kg UGV).
    battery_capacity_ah: float = 10.0
    battery_cells: int = 6
    idle_power_w: float = 15.0
    drive_efficiency: float = 0.6

    @property
    def yaw_inertia_kg_m2(self):
        return self.mass_kg * (self.wheelbase_m ** 2 + (2 * self.half_track_m) ** 2) / 12.0

    @property
    def no_load_speed_m_s(self):
        """Side speed at which thrust vanishes, chosen so full thrust balances drag at top speed."""
        full = 4 * (self.thrust_a + self.thrust_b + self.thrust_c)
        return self.top_speed_m_s / (1.0 - 4 * self.wheel_friction_n / full)

    @property
    def wheel_friction_n(self):
        return self.drag_coeff * self.mass_kg * GRAVITY_M_S2 / 4.0

    @property
    def yaw_resist_moment_nm(self):
        return self.drag_coeff * self.mass_kg * GRAVITY_M_S2 * self.wheelbase_m / 2.0


def thrust_n(params: UgvParams, u: float) -> float:
    """Static thrust of one thruster for a normalised command u (paper's curve). For Python callers
    (the controller side, the X-Plane double): the plant itself uses ugv.c's."""
    mag = abs(u)
    if mag <= params.deadband_u:
        return 0.0
    mag = min(mag, 1.0)
    force = params.thrust_a * mag * mag + params.thrust_b * mag + params.thrust_c
    return math.copysign(force, u)


def throttle_for_thrust(params: UgvParams, force_n: float) -> float:
    """Inverse of thrust_n on [0, 1] (what a controller uses as feed-forward)."""
    if force_n <= 0.0:
        return 0.0
    a, b, c = params.thrust_a, params.thrust_b, params.thrust_c
    u = (-b + math.sqrt(b * b + 4 * a * max(force_n - c, 0.0))) / (2 * a)
    return min(max(u, params.deadband_u + 1e-6), 1.0)


def battery_voltage(cells: int, soc: float) -> float:
    """Open-circuit LiPo voltage: 3.5 V/cell empty to 4.2 V/cell full, roughly linear in between
    (ugv.c's for the plant's own steps)."""
    return cells * (3.5 + 0.7 * min(max(soc, 0.0), 1.0))


# State, s: the plant's whole dynamic state (ugv.c's S_*).
S_NORTH, S_EAST, S_YAW, S_SPEED, S_YAW_RATE, S_ACCEL = range(6)   # m, m, rad, m/s (CG, forward), rad/s, m/s^2
S_THRUST = 6              # 4 motor-lagged commands: thrusters 1, 2 (left), 3, 4 (right)
S_SOC, S_CURRENT = 10, 11  # state of charge 0..1, battery current [A]
S_STEPS = 12              # steps taken (by step() or by C code through c_plant()): the truth notices them
S_N = 13
# Constants, k, from UgvParams and UgvPlant (ugv.c's K_*).
(K_MASS, K_HALF_TRACK, K_INERTIA, K_THRUST_A, K_THRUST_B, K_THRUST_C, K_DEADBAND, K_REVERSIBLE,
 K_MOTOR_LAG, K_V_NOLOAD, K_RESIST_NM, K_YAW_RESIST_RATE, K_SIDE_FRICTION,
 K_IDLE_POWER, K_DRIVE_EFFICIENCY, K_CELLS, K_CAPACITY_C,
 K_DECK_HEIGHT, K_DECK_HALF_LENGTH, K_DECK_HALF_WIDTH, K_DECK_OFFSET_X, K_GRAVITY, K_RATE_HZ, K_N) = range(24)
# plantlib.h's sizes of the ground truth (COOP_T_*) and of a deck row (COOP_DECK_*).
TRUTH_N, DECK_N = 20, 9


class CoopUgv(ctypes.Structure):
    """plantlib.h's coop_ugv."""
    _fields_ = [("s", clib.c_double_p), ("k", clib.c_double_p)]


_ugv_p = ctypes.POINTER(CoopUgv)
_ugv_step = clib.declare("coop_ugv_step", None, _ugv_p, clib.c_double_p, ctypes.c_double)
_ugv_truth = clib.declare("coop_ugv_truth", None, _ugv_p, clib.c_double_p)
_ugv_deck = clib.declare("coop_ugv_deck", None, _ugv_p, clib.c_double_p)
_ugv_deck_surface = clib.declare("coop_ugv_deck_surface", ctypes.c_int, _ugv_p, ctypes.c_double, ctypes.c_double,
                                 clib.c_double_p)


def _check_layout():
    sizes = (ctypes.c_int * 4)()
    clib.declare("coop_ugv_layout", None, ctypes.POINTER(ctypes.c_int))(sizes)
    expected = (S_N, K_N, TRUTH_N, DECK_N)
    if tuple(sizes) != expected:
        raise ImportError(f"bridge/plants/c/ugv.c's layout {tuple(sizes)} is not ugv.py's {expected}: "
                          "rebuild the plant library (make install)")


_check_layout()


def _view(array: np.ndarray):
    """A ctypes array over a float64 array's memory: its items read as Python floats, faster than
    numpy's indexing (the caller keeps the array alive)."""
    return (ctypes.c_double * len(array)).from_address(array.ctypes.data)


def _state(index, doc):
    """A read-write property over one entry of the plant's state array."""
    def set_value(self, value):
        self._sv[index] = value
        self._truth_dirty = True
    return property(lambda self: self._sv[index], set_value, doc=doc)


class UgvPlant:
    rate_hz = 200     # semi-implicit Euler; the fastest dynamics (50 ms motor lag) are 10 steps long
    substeps = True   # step(dt) splits a longer dt into 1 / rate_hz steps (the world may step slower)
    name = "rover"

    def __init__(self, params: UgvParams | None = None):
        self.p = p = params or UgvParams()
        k = np.zeros(K_N)
        k[K_MASS], k[K_HALF_TRACK], k[K_INERTIA] = p.mass_kg, p.half_track_m, p.yaw_inertia_kg_m2
        k[K_THRUST_A], k[K_THRUST_B], k[K_THRUST_C] = p.thrust_a, p.thrust_b, p.thrust_c
        k[K_DEADBAND], k[K_REVERSIBLE], k[K_MOTOR_LAG] = p.deadband_u, 1.0 if p.reversible else 0.0, p.motor_lag_s
        k[K_V_NOLOAD], k[K_RESIST_NM] = p.no_load_speed_m_s, p.yaw_resist_moment_nm
        k[K_YAW_RESIST_RATE], k[K_SIDE_FRICTION] = p.yaw_resist_rate_rad_s, 2.0 * p.wheel_friction_n
        k[K_IDLE_POWER], k[K_DRIVE_EFFICIENCY] = p.idle_power_w, p.drive_efficiency
        k[K_CELLS], k[K_CAPACITY_C] = p.battery_cells, p.battery_capacity_ah * 3600.0
        k[K_DECK_HEIGHT], k[K_DECK_OFFSET_X] = p.deck_height_m, p.deck_offset_x_m
        k[K_DECK_HALF_LENGTH], k[K_DECK_HALF_WIDTH] = p.deck_length_m / 2, p.deck_width_m / 2
        k[K_GRAVITY], k[K_RATE_HZ] = GRAVITY_M_S2, self.rate_hz
        self._k = k
        self._s = np.zeros(S_N)
        self._bind()
        self.reset()

    def _bind(self):
        """The C views of this plant's arrays (rebuilt for a copy, never copied)."""
        self._truth_array = np.zeros(TRUTH_N)
        self._deck = np.zeros(DECK_N)
        self._surface = (ctypes.c_double * 5)()      # down, velocity NED, yaw rate
        self._c = CoopUgv(clib.doubles(self._s), clib.doubles(self._k))
        self._c_ptr = ctypes.pointer(self._c)
        self._sv = _view(self._s)
        self._controls = (ctypes.c_double * 4)()
        self._truth_ptr = clib.doubles(self._truth_array)
        self._deck_ptr = clib.doubles(self._deck)

    _BOUND = (      # what _bind makes: left out of a copy or a pickle, made anew for it
        "_truth_array", "_deck", "_surface", "_c", "_c_ptr", "_sv", "_controls", "_truth_ptr", "_deck_ptr")

    def __getstate__(self):
        return {name: value for name, value in self.__dict__.items() if name not in self._BOUND}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._bind()

    def reset(self, pos_ned_m=(0.0, 0.0, 0.0), yaw_rad=0.0):
        s = self._s
        s[:] = 0.0                         # at rest, motors off
        s[S_NORTH], s[S_EAST], s[S_YAW] = float(pos_ned_m[0]), float(pos_ned_m[1]), yaw_rad
        s[S_SOC] = 1.0
        self._truth = TruthState()
        self._truth_dirty, self._truth_steps = True, 0.0      # filled when first read

    # --- state ----------------------------------------------------------------------------
    north_m = _state(S_NORTH, "CG north of home [m]")
    east_m = _state(S_EAST, "CG east of home [m]")
    yaw_rad = _state(S_YAW, "heading [rad], in [-pi, pi)")
    speed_m_s = _state(S_SPEED, "forward speed of the CG [m/s]")
    yaw_rate_rad_s = _state(S_YAW_RATE, "[rad/s], NED: positive turning right")
    accel_m_s2 = _state(S_ACCEL, "forward acceleration in the last step [m/s^2]")
    soc = _state(S_SOC, "battery state of charge, 0..1")
    current_a = _state(S_CURRENT, "battery current in the last step [A]")

    @property
    def thrust_state(self):
        """The four motor-lagged commands (a copy)."""
        return self._sv[S_THRUST:S_THRUST + 4]

    @thrust_state.setter
    def thrust_state(self, commands):
        self._sv[S_THRUST:S_THRUST + 4] = list(commands)
        self._truth_dirty = True

    @property
    def v_noload_m_s(self):
        return self._k[K_V_NOLOAD].item()

    @property
    def resist_nm(self):
        return self._k[K_RESIST_NM].item()

    @property
    def inertia_kg_m2(self):
        return self._k[K_INERTIA].item()

    @property
    def side_friction_n(self):
        return self._k[K_SIDE_FRICTION].item()

    # --- dynamics -------------------------------------------------------------------------
    def step(self, controls, dt: float) -> None:
        """Hold the controls for dt, in steps of at most 1 / rate_hz (ugv.c clamps them, NaN is off;
        missing channels are off). A dt outside (0, 1000) s is no step."""
        head = controls[:4]
        if len(head) < 4:
            head = list(head) + [0.0] * (4 - len(head))
        self._controls[:] = head
        _ugv_step(self._c_ptr, self._controls, dt)

    def battery_recharge(self, power_w: float, dt: float) -> None:
        volts = battery_voltage(self.p.battery_cells, self.soc)
        self.soc = min(1.0, self.soc + power_w / volts * dt / (self.p.battery_capacity_ah * 3600.0))

    # --- outputs --------------------------------------------------------------------------
    @property
    def truth(self) -> TruthState:
        """The truth now: brought up to date when read after a step (Python's or C's) or a change."""
        steps = self._sv[S_STEPS]
        if self._truth_dirty or steps != self._truth_steps:
            t = self._truth
            p, v, q, w, f = t.pos_ned_m, t.vel_ned_m_s, t.quat_wxyz, t.omega_body_rad_s, t.specific_force_body_m_s2
            # The lists updated in place, in one unpacking (the cheapest way through Python).
            (p[0], p[1], p[2], v[0], v[1], v[2], q[0], q[1], q[2], q[3], w[0], w[1], w[2], f[0], f[1], f[2],
             t.battery_remaining, t.battery_voltage_v, t.battery_current_a, on_ground) = self.truth_array().tolist()
            t.on_ground = on_ground != 0.0
            self._truth_dirty, self._truth_steps = False, steps
        return self._truth

    def truth_array(self) -> np.ndarray:
        """The truth now as plantlib.h's COOP_T_* values (one array, refilled by each call)."""
        _ugv_truth(self._c_ptr, self._truth_ptr)
        return self._truth_array

    def c_plant(self):
        """A ctypes pointer to this plant's coop_ugv (valid while the plant lives)."""
        return self._c_ptr

    @property
    def wheel_speeds_rad_s(self):
        """(left, right) wheel angular speeds, for odometry and the kinematic check."""
        half = self.p.half_track_m
        r = self.p.wheel_radius_m
        return ((self.speed_m_s + half * self.yaw_rate_rad_s) / r,
                (self.speed_m_s - half * self.yaw_rate_rad_s) / r)

    def deck_row(self) -> np.ndarray:
        """The deck as it is now, one COOP_DECK_* row (one array, refreshed by each call)."""
        _ugv_deck(self._c_ptr, self._deck_ptr)
        return self._deck

    def deck_surface(self, north_m: float, east_m: float):
        """The pad surface under (north, east), or None when the point is off the deck.

        Returns (surface_down_m, surface_velocity_ned, yaw_rate_rad_s): what a helicopter standing
        there touches and is carried with.
        """
        f = self._surface
        if not _ugv_deck_surface(self._c_ptr, north_m, east_m, f):
            return None
        return (f[0], (f[1], f[2], f[3]), f[4])

    def deck_centre_ned(self):
        p = self.p
        return (self.north_m + p.deck_offset_x_m * math.cos(self.yaw_rad),
                self.east_m + p.deck_offset_x_m * math.sin(self.yaw_rad), -p.deck_height_m)
