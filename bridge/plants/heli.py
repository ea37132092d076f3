"""Small electric single-rotor helicopter (X-Cell 60 class) as a physical plant, 400 Hz.

Model (reference vehicle-dynamics.md section 5; parameters in ``heli_params.py``):
  * 6-DOF rigid body, diagonal inertia, NED position/velocity, body rates, quaternion.
  * Main and tail rotor: blade-element thrust with uniform momentum inflow (Gavrilets, 5.2), the
    inflow solved by a Newton step warm-started from the previous step; rotor torque from induced +
    profile power; Cheeseman-Bennett ground effect on the main rotor's inflow (5.4).  The tail
    rotor's own torque (about the body y axis) and the horizontal fin are neglected, as in 5.2-5.4.
  * First-order tip-path-plane flapping with hub stiffness K_beta and thrust offset (5.3).
  * Fuselage drag in the rotor downwash, vertical fin with tail-rotor blockage (5.4).
  * Rotor speed: rotor + motor inertia driven by a brushless motor through a gear; ESC governor
    (PI on head speed with soft start); LiPo battery with OCV(SoC) and internal resistance (5.7).
  * Servos: transport delay -> slew-rate limit -> second-order lag, per channel (5.5).  No CCPM
    mixing: the X-Cell 60 uses mechanical mixing with one servo per axis.
  * Landing gear: four skid contact points with spring-damper normal force and elasto-plastic
    (stick-slip) Coulomb friction measured relative to the surface, so a deck's velocity and yaw
    rate carry the helicopter (5.6 option B, SIM_Ship-style relative contact velocity).
  No artificial stability or damping anywhere: every force comes from a physical term.

Control channels (DESIGN 3), after clamping to range (NaN -> 0):
  0 lateral cyclic  [-1, 1]  + = roll right : b1 (TPP tilt right) grows, ``cyclic_range_rad`` per unit.
  1 longitudinal    [-1, 1]  + = nose UP (stick pulled back): a1 (TPP tilt aft) grows.
  2 tail rotor      [-1, 1]  + = yaw right (clockwise from above): more tail pitch -> more thrust to
                              the left on the tail (the main rotor turns clockwise, its torque yaws
                              the nose left).
  3 collective      [-1, 1]  linear over +-collective_range_rad (-1 = -12 deg, +1 = +12 deg).
  4 throttle        [0, 1]   governor head-speed set-point as a fraction of nominal; 0 = motor off.

Integrator, and why: one force evaluation per step.  The reference suggests RK4, but four force
evaluations per step would cost four times as much for no gain at 400 Hz, so:
  * Translation and rotation: semi-implicit (symplectic) Euler -- velocities first, then positions
    and the quaternion with the *new* rates.  This keeps the lightly damped flap-body and gear modes
    (omega h <= 0.2 at 400 Hz) stable with negligible numerical damping, and has bounded energy error.
  * Quaternion: exact exponential for constant body rate over the step, renormalised every step.
  * Flapping: the TPP equations are linear first-order in a1, b1; they are advanced with the exact
    exponential of their own time constant using the new body rates, which is unconditionally
    stable and couples to the body in the symplectic order (body sees b1(t), b1 sees p(t+h)).
  * Inflow: quasi-steady momentum balance, one Newton step per physics step from the last solution.
  * Rotor speed, governor, servos, battery: explicit Euler; their time constants are >= 10 h.
  Steps longer than 1.5 / rate_hz are split into equal sub-steps.

A world step is C (``c/heli.c``; its arrays in ``heli_physics.py``): control sanitising, substeps,
the servo delay line, the surface and wind look-ups and the equations of motion. This class keeps
the interface and owns the arrays. The surface under the helicopter is the deck table
(``set_decks``: decks extrapolated at constant speed and yaw rate, flat ground at down 0 elsewhere),
or, if ``surface`` is set, a Python callable asked once per substep. ``c_plant()`` hands the plant
to C code that steps it itself (an autopilot hosting it).

Frames: NED world, body x forward, y right, z down; ``quat_wxyz`` rotates body vectors into NED.
"""
from __future__ import annotations

import ctypes
import math

import numpy as np

from bridge.plants import clib
from bridge.plants import heli_physics as phys
from bridge.plants.heli_params import HELI_PARAMS, HeliParams, make_params  # noqa: F401 (re-export)
from bridge.plants.heli_physics import STATE_NAMES  # noqa: F401 (re-export)
from bridge.plants.state import TruthState


def _tolerant_controls(controls, out):
    """out[0:5] = the controls as floats, a missing or unparsable entry as 0 (C clamps to range)."""
    for i in range(5):
        try:
            out[i] = float(controls[i])
        except (TypeError, ValueError, IndexError, KeyError):
            out[i] = 0.0


# The servo delay line holds servo_delay_s of substeps down to this length (its capacity is fixed
# when the plant is built); with shorter substeps it holds what fits: a shorter delay. The world's
# substeps are 2.5 ms.
SHORTEST_DELAYED_SUBSTEP_S = 1e-4
_DECK_ROWS_MIN = 4                # deck table capacity a plant starts with


# truth's slices of the truth array, bound once (truth is rebuilt at 400 Hz)
_POS, _VEL = slice(phys.T_PN, phys.T_PD + 1), slice(phys.T_VN, phys.T_VD + 1)
_QUAT, _OMEGA = slice(phys.T_QW, phys.T_QZ + 1), slice(phys.T_WP, phys.T_WR + 1)
_FORCE = slice(phys.T_FX, phys.T_FZ + 1)
_SOC, _BATTERY_V, _BATTERY_I, _ON_GROUND = phys.T_SOC, phys.T_BATTERY_V, phys.T_BATTERY_A, phys.T_ON_GROUND
_PN, _PE, _TIME_S, _SPLIT_H = phys.PN, phys.PE, phys.TIME_S, phys.SPLIT_H
_heli_step, _heli_prepare, _heli_substep, _heli_truth = phys.step, phys.prepare, phys.substep, phys.truth
_c_double = ctypes.c_double
_FLAT = (0.0, (0.0, 0.0, 0.0), 0.0)


def _state_slice(first, count):
    """A list-valued property over x[first:first + count] (pos, vel, quat, omega)."""
    def get(self):
        return self._x[first:first + count].tolist()

    def put(self, values):
        self._x[first:first + count] = [float(v) for v in values]
        self._truth_dirty = True
    return property(get, put)


def _state_value(index):
    def get(self):
        return float(self._x[index])

    def put(self, value):
        self._x[index] = float(value)
        self._truth_dirty = True
    return property(get, put)


def _aux_value(index):
    return property(lambda self: float(self._aux[index]))


class HeliPlant:
    """Physical helicopter plant; see the module docstring for model, signs and integrator."""

    rate_hz = phys.RATE_HZ
    substeps = True   # step(dt) splits a longer dt into equal steps of at most 1.5 / rate_hz
    surface = None   # optional callable (north, east) -> (surface_down, (vn, ve, vd), yaw_rate) or None

    def __init__(self, params=None, seed: int = 0, wind=None):
        self.params: HeliParams = make_params(params)
        # The physics is deterministic; the seed is kept for interface symmetry with the other plants.
        self.seed = seed
        self._k, self._contacts = phys.pack_constants(self.params)
        p = self.params
        self.main_solidity = p.main_blade_count * p.main_chord_m / (math.pi * p.main_radius_m)
        self._x = np.zeros(phys.N_STATE)
        self._aux = np.zeros(phys.N_AUX)
        self._anchors = np.zeros(2 * len(self._contacts))    # friction spring stretch (n, e) per contact point
        self._delay = np.zeros((max(1, math.ceil(p.servo_delay_s / SHORTEST_DELAYED_SUBSTEP_S)), 4))
        self._decks = np.zeros((_DECK_ROWS_MIN, phys.DECK_N))
        self._n_decks = 0
        self._truth_out = np.zeros(phys.TRUTH_N)
        self._truth = TruthState()
        self._truth_time_s = None
        self._wind = wind
        self._bind()
        self.reset()

    # ------------------------------------------------------------------------------------------
    # the C view of the plant
    _CTYPES_ATTRIBUTES = ("_c", "_c_ref", "_controls", "_servo_cmd", "_truth_ptr")

    def _bind(self) -> None:
        """Build the coop_heli over this plant's arrays, and the ctypes buffers the calls use."""
        c = phys.CoopHeli()
        doubles = clib.doubles
        c.x, c.aux, c.k = doubles(self._x), doubles(self._aux), doubles(self._k)
        c.contacts, c.n_contacts = doubles(self._contacts), len(self._contacts)
        c.anchors = doubles(self._anchors)
        c.delay, c.delay_capacity = doubles(self._delay), len(self._delay)
        c.decks, c.n_decks = doubles(self._decks), self._n_decks
        self._c, self._c_ref = c, ctypes.pointer(c)
        self._controls = (ctypes.c_double * 5)()
        self._servo_cmd = (ctypes.c_double * 4)()
        self._truth_ptr = doubles(self._truth_out)
        self._bind_wind()

    def _bind_wind(self) -> None:
        wind, c = self._wind, self._c
        if wind is None:
            c.wind, c.wind_rng = None, None
        else:
            c.wind, c.wind_rng = clib.doubles(wind.w), clib.words(wind.rng)

    def __getstate__(self):
        """For copy and pickle: the arrays, without the ctypes objects that point into them."""
        state = self.__dict__.copy()
        for name in self._CTYPES_ATTRIBUTES:
            del state[name]
        return state

    def __setstate__(self, state) -> None:
        self.__dict__.update(state)
        self._bind()

    def c_plant(self):
        """A ctypes pointer to this plant's coop_heli (plantlib.h), for C code that steps it
        (coop_heli_step). The plant keeps it alive and up to date (a new wind, a larger deck table)."""
        return self._c_ref

    @property
    def wind(self):
        """The wind at this vehicle (a bridge.wind.Wind) or None for still air; settable at any time."""
        return self._wind

    @wind.setter
    def wind(self, wind) -> None:
        self._wind = wind
        self._bind_wind()

    def set_decks(self, rows) -> None:
        """The landing decks as they are now: rows of DECK_N values (plantlib.h's COOP_DECK_*
        columns). Each substep extrapolates them over the time since (constant speed and yaw rate)."""
        try:                                      # (numpy would broadcast a short row)
            whole = all(len(row) == phys.DECK_N for row in rows)
        except TypeError:
            whole = False
        if not whole:
            raise ValueError(f"a deck table is rows of {phys.DECK_N} values, got {rows!r}")
        n = len(rows)
        if n > len(self._decks):
            self._decks = np.zeros((n, phys.DECK_N))
            self._c.decks = clib.doubles(self._decks)
        if n:
            self._decks[:n] = rows
        self._n_decks = self._c.n_decks = n
        self._aux[phys.DECK_AGE] = 0.0

    def reset(self, pos_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        """At rest on the surface below pos_ned_m (north, east used), rotor stopped, battery full."""
        p = self.params
        north, east = float(pos_ned_m[0]), float(pos_ned_m[1])
        surface_down, (svn, sve, svd), surface_yaw_rate = self._surface_at(north, east)
        settle = p.gear_static_deflection_m             # static skid compression: no drop, no bounce
        half = 0.5 * float(yaw_rad)
        x, aux = self._x, self._aux
        x[:] = 0.0
        x[phys.PN:phys.PD + 1] = [north, east, surface_down - p.skid_depth_m + settle]
        x[phys.VN:phys.VD + 1] = [svn, sve, svd]        # moving with the deck it stands on
        x[phys.QW], x[phys.QZ] = math.cos(half), math.sin(half)
        x[phys.WR] = float(surface_yaw_rate)
        x[phys.SOC] = 1.0
        aux[:phys.DECK_AGE] = 0.0                       # the deck table's age is the world's: kept
        aux[phys.OCV_SOC] = -1.0                        # forces an OCV evaluation on the first step
        aux[phys.OCV_V] = aux[phys.BATTERY_V] = self._ocv(1.0)
        aux[phys.ON_GROUND] = 1.0
        aux[phys.TAIL_PITCH] = p.tail_pitch_trim_rad
        aux[phys.FORCE_Z] = -p.gravity_m_s2
        self._anchors[:] = 0.0
        self._truth_dirty = True

    # ------------------------------------------------------------------------------------------
    # state and diagnostics
    pos = _state_slice(phys.PN, 3)
    vel = _state_slice(phys.VN, 3)
    quat = _state_slice(phys.QW, 4)
    omega = _state_slice(phys.WP, 3)
    flap_a1_rad = _state_value(phys.A1)
    flap_b1_rad = _state_value(phys.B1)
    rotor_speed_rad_s = _state_value(phys.ROTOR)
    soc = _state_value(phys.SOC)
    main_inflow_ratio = _state_value(phys.LAM_MAIN)     # lambda_0: induced velocity / tip speed
    time_s = _aux_value(phys.TIME_S)
    throttle = _aux_value(phys.THROTTLE)
    duty = _aux_value(phys.DUTY)
    motor_current_a = _aux_value(phys.MOTOR_I)
    battery_current_a = _aux_value(phys.BATTERY_I)
    battery_voltage_v = _aux_value(phys.BATTERY_V)
    power_w = _aux_value(phys.POWER)
    shaft_power_w = _aux_value(phys.SHAFT_POWER)
    main_thrust_n = _aux_value(phys.MAIN_THRUST)
    main_torque_nm = _aux_value(phys.MAIN_TORQUE)
    tail_thrust_n = _aux_value(phys.TAIL_THRUST)
    tail_torque_nm = _aux_value(phys.TAIL_TORQUE)
    collective_rad = _aux_value(phys.COLLECTIVE)
    tail_pitch_rad = _aux_value(phys.TAIL_PITCH)
    lateral_cyclic_rad = _aux_value(phys.LAT_CYCLIC)
    longitudinal_cyclic_rad = _aux_value(phys.LON_CYCLIC)
    ground_effect_factor = _aux_value(phys.GROUND_FACTOR)

    @property
    def on_ground(self) -> bool:
        return bool(self._aux[phys.ON_GROUND])

    @on_ground.setter
    def on_ground(self, value: bool) -> None:
        self._aux[phys.ON_GROUND] = 1.0 if value else 0.0
        self._truth_dirty = True

    @property
    def wind_ned_m_s(self) -> tuple:
        return tuple(self._aux[phys.WIND_N:phys.WIND_D + 1].tolist())

    @property
    def rotor_rpm(self) -> float:
        return self.rotor_speed_rad_s * 60.0 / (2.0 * math.pi)

    @property
    def collective_deg(self) -> float:
        return math.degrees(self.collective_rad)

    @property
    def servo_positions(self) -> tuple:
        """Servo outputs (lat, lon, ped, col), normalised like the controls."""
        return tuple(self._x[phys.SERVO_POS:phys.SERVO_POS + 4].tolist())

    def _surface_at(self, north, east):
        surface = self.surface
        if surface is not None:
            result = surface(north, east)
            return _FLAT if result is None else result
        down, vel, yaw_rate = ctypes.c_double(), (ctypes.c_double * 3)(), ctypes.c_double()
        if phys.deck_surface(self._c.decks, self._n_decks, float(self._aux[phys.DECK_AGE]), north, east,
                             ctypes.byref(down), vel, ctypes.byref(yaw_rate)):
            return down.value, tuple(vel), yaw_rate.value
        return _FLAT

    def _ocv(self, soc):
        """Pack open-circuit voltage; an empty pack (SoC 0) delivers nothing."""
        return phys.open_circuit_voltage(self._k, soc)

    def open_circuit_voltage_v(self) -> float:
        return self._ocv(self.soc)

    # ------------------------------------------------------------------------------------------
    # public stepping
    def step(self, controls, dt: float) -> None:
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            return
        values = self._controls
        try:
            values[:] = controls
        except (TypeError, ValueError, IndexError, KeyError):
            _tolerant_controls(controls, values)
        surface = self.surface
        if surface is None:
            _heli_step(self._c_ref, values, _c_double(dt))      # the whole step in C
        else:
            self._step_on(surface, values, dt)
        self._truth_dirty = True

    def _step_on(self, surface, controls, dt) -> None:
        """The step with the surface from a Python callable, asked once per substep."""
        c, servo_cmd, x = self._c_ref, self._servo_cmd, self._x
        substeps = _heli_prepare(c, controls, _c_double(dt), servo_cmd)
        h = _c_double(self._aux[_SPLIT_H])
        for _ in range(substeps):
            result = surface(float(x[_PN]), float(x[_PE]))
            surface_down, (svn, sve, svd), surface_yaw_rate = _FLAT if result is None else result
            _heli_substep(c, servo_cmd, _c_double(surface_down), _c_double(svn), _c_double(sve), _c_double(svd),
                          _c_double(surface_yaw_rate), h)

    def battery_recharge(self, power_w: float, dt: float) -> None:
        """Charge the pack with power_w (W) for dt (s); the charge current is power / open-circuit volts."""
        if not (power_w > 0.0 and dt > 0.0):
            return
        current = power_w / max(self._ocv(self.soc), self._k[phys.K_OCV])   # empty pack charges at the knee
        self.soc = min(1.0, self.soc + current * dt / (3600.0 * self.params.battery_capacity_ah))
        self._aux[phys.BATTERY_V] = self._ocv(self.soc)
        self._truth_dirty = True

    def truth_array(self) -> np.ndarray:
        """The ground truth as plantlib.h's COOP_T_* values (one array, refilled by each call)."""
        _heli_truth(self._c_ref, self._truth_ptr)
        return self._truth_out

    @property
    def truth(self) -> TruthState:
        time_s = float(self._aux[_TIME_S])        # also notices steps taken by C code (c_plant)
        if self._truth_dirty or time_s != self._truth_time_s:
            t = self._truth
            v = self.truth_array().tolist()
            t.pos_ned_m = v[_POS]
            t.vel_ned_m_s = v[_VEL]
            t.quat_wxyz = v[_QUAT]
            t.omega_body_rad_s = v[_OMEGA]
            t.battery_remaining = v[_SOC]
            t.specific_force_body_m_s2 = v[_FORCE]
            t.battery_voltage_v = v[_BATTERY_V]
            t.battery_current_a = v[_BATTERY_I]
            t.on_ground = v[_ON_GROUND] != 0.0
            self._truth_time_s = time_s
            self._truth_dirty = False
        return self._truth

    # ------------------------------------------------------------------------------------------
    # state access for diagnostics, trimming and linearisation (not used by the world)
    def get_state(self) -> list:
        return self._x.tolist()

    def set_state(self, x) -> None:
        self._x[:] = [float(v) for v in x]
        self._truth_dirty = True

    def fill_servo_delay(self, servo_cmd, dt: float) -> None:
        """Fill the servo delay line with one command (servo_cmd = lat, lon, ped, col) for substeps of
        dt, e.g. when starting a test or a scenario in trimmed flight."""
        command = (ctypes.c_double * 4)(*[float(servo_cmd[i]) for i in range(4)])
        phys.fill_servo_delay(self._c_ref, command, float(dt))
