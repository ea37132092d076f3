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

The arithmetic of one step is compiled (``heli_physics.py``, numba); this class keeps the interface:
controls, the servo delay line, the surface and wind look-ups, truth and diagnostics.

Frames: NED world, body x forward, y right, z down; ``quat_wxyz`` rotates body vectors into NED.
"""
from __future__ import annotations

import math

import numpy as np

from bridge.plants import heli_physics as phys
from bridge.plants.heli_params import HELI_PARAMS, HeliParams, make_params  # noqa: F401 (re-export)
from bridge.plants.heli_physics import STATE_NAMES  # noqa: F401 (re-export)
from bridge.plants.state import TruthState


def _sanitised_controls(controls):
    """(lat, lon, ped, col, throttle) clamped to range; NaN, missing or unparsable entries -> 0."""
    try:
        values = [float(controls[0]), float(controls[1]), float(controls[2]), float(controls[3]),
                  float(controls[4])]
    except (TypeError, ValueError, IndexError, KeyError):
        values = []
        for i in range(5):
            try:
                values.append(float(controls[i]))
            except (TypeError, ValueError, IndexError, KeyError):
                values.append(0.0)
    for i in range(5):
        x = values[i]
        low = -1.0 if i < 4 else 0.0
        if x != x:                    # NaN
            values[i] = 0.0
        elif x < low:
            values[i] = low
        elif x > 1.0:
            values[i] = 1.0
    return values


# truth's slices of the state arrays, bound once (truth is rebuilt at 400 Hz)
_POS, _VEL = slice(phys.PN, phys.PD + 1), slice(phys.VN, phys.VD + 1)
_QUAT, _OMEGA = slice(phys.QW, phys.QZ + 1), slice(phys.WP, phys.WR + 1)
_FORCE = slice(phys.FORCE_X, phys.FORCE_Z + 1)
_SOC, _BATTERY_V, _BATTERY_I, _ON_GROUND = phys.SOC, phys.BATTERY_V, phys.BATTERY_I, phys.ON_GROUND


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

    rate_hz = 400
    substeps = True   # step(dt) splits a longer dt into equal steps of at most 1.5 / rate_hz
    surface = None   # optional callable (north, east) -> (surface_down, (vn, ve, vd), yaw_rate) or None

    def __init__(self, params=None, seed: int = 0, wind=None):
        self.params: HeliParams = make_params(params)
        # The physics is deterministic; the seed is kept for interface symmetry with the other plants.
        self.seed = seed
        self.wind = wind
        self._k, self._contacts = phys.pack_constants(self.params)
        p = self.params
        self.main_solidity = p.main_blade_count * p.main_chord_m / (math.pi * p.main_radius_m)
        self._x = np.zeros(phys.N_STATE)
        self._aux = np.zeros(phys.N_AUX)
        self._anchors = np.zeros(2 * len(self._contacts))    # friction spring stretch (n, e) per contact point
        self._truth = TruthState()
        self._split_dt, self._split = None, (1, 0.0)     # the last step's dt and its (substeps, h)
        self.reset()
        phys.warm_up()              # compile (or load from numba's cache) now, not in a lockstep cycle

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
        aux[:] = 0.0
        aux[phys.OCV_SOC] = -1.0                        # forces an OCV evaluation on the first step
        aux[phys.OCV_V] = aux[phys.BATTERY_V] = self._ocv(1.0)
        aux[phys.ON_GROUND] = 1.0
        aux[phys.TAIL_PITCH] = p.tail_pitch_trim_rad
        aux[phys.FORCE_Z] = -p.gravity_m_s2
        self._anchors[:] = 0.0
        self._delay_dt = None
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
        result = surface(north, east) if surface is not None else None
        if result is None:
            return 0.0, (0.0, 0.0, 0.0), 0.0
        return result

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
        if not 0.0 < dt < 1e3:                    # also rejects NaN and inf
            return
        lat, lon, ped, col, throttle = _sanitised_controls(controls)
        self._aux[phys.THROTTLE] = throttle
        if dt != self._split_dt:                  # the world's step rarely changes: split it once
            substeps = int(math.ceil(dt * self.rate_hz / 1.5 - 1e-9)) if dt * self.rate_hz > 1.5 else 1
            self._split_dt, self._split = dt, (substeps, dt / substeps)
        substeps, h = self._split
        servo_cmd = (lat, lon, ped, col)
        for _ in range(substeps):
            self._step_once(servo_cmd, h)
        self._truth_dirty = True

    def _step_once(self, servo_cmd, h):
        """The servo delay line, the surface and the wind here; the physics in one compiled call."""
        if self._delay_dt != h:
            self.fill_servo_delay(servo_cmd, h)
        buf = self._delay_buf
        if buf:
            i = self._delay_idx
            delayed = buf[i]
            buf[i] = servo_cmd
            i += 1
            self._delay_idx = 0 if i == len(buf) else i
        else:
            delayed = servo_cmd
        x, wind = self._x, self.wind
        pn, pe, pd = x[_POS].tolist()
        surface_down, (svn, sve, svd), surface_yaw_rate = self._surface_at(pn, pe)
        if wind is not None:
            alt_agl = surface_down - pd
            wind_n, wind_e, wind_d = wind.step(h, alt_agl if alt_agl > 0.0 else 0.0, float(self._aux[phys.AIRSPEED]))
        else:
            wind_n = wind_e = wind_d = 0.0
        phys.step_once(x, self._aux, self._k, self._contacts, self._anchors, *delayed, surface_down, svn, sve, svd,
                       surface_yaw_rate, wind_n, wind_e, wind_d, h)

    def battery_recharge(self, power_w: float, dt: float) -> None:
        """Charge the pack with power_w (W) for dt (s); the charge current is power / open-circuit volts."""
        if not (power_w > 0.0 and dt > 0.0):
            return
        current = power_w / max(self._ocv(self.soc), self._k[phys.K_OCV])   # empty pack charges at the knee
        self.soc = min(1.0, self.soc + current * dt / (3600.0 * self.params.battery_capacity_ah))
        self._aux[phys.BATTERY_V] = self._ocv(self.soc)
        self._truth_dirty = True

    @property
    def truth(self) -> TruthState:
        if self._truth_dirty:
            t = self._truth
            x, aux = self._x.tolist(), self._aux.tolist()
            t.pos_ned_m = x[_POS]
            t.vel_ned_m_s = x[_VEL]
            t.quat_wxyz = x[_QUAT]
            t.omega_body_rad_s = x[_OMEGA]
            t.battery_remaining = x[_SOC]
            t.specific_force_body_m_s2 = aux[_FORCE]
            t.battery_voltage_v = aux[_BATTERY_V]
            t.battery_current_a = aux[_BATTERY_I]
            t.on_ground = aux[_ON_GROUND] != 0.0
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
        """Fill the servo delay line with one command (servo_cmd = lat, lon, ped, col), e.g. when
        starting a test or a scenario in trimmed flight."""
        n = int(round(self.params.servo_delay_s / dt))
        self._delay_buf = [tuple(float(v) for v in servo_cmd)] * n
        self._delay_idx = 0
        self._delay_dt = dt
