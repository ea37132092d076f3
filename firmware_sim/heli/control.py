"""Single-rotor helicopter control: the ArduPilot-TradHeli / PX4-multicopter cascade (reference
vehicle-dynamics.md 2.2, 7.1, 7.2, 7.6), at 400 Hz. The loops are compiled (firmware_sim/c:
heli_outer.c, heli_inner.c); this class holds their state, gains and parameters, decides what a
setpoint asks for and hands it to them as numbers, and keeps the mode logic.

  position P -> velocity PID (+ velocity and acceleration feed-forward) -> acceleration
    -> lean angles (tilt limit, hover roll trim)                          } outer, every H_OUTER_DIV
  altitude P -> climb-rate PI -> acceleration -> collective               } cycles (50 Hz)
    (hover-collective feed-forward, tilt boost, learning of H_COL_HOVER)
  attitude target -> input shaping (sqrt controller, rate and acceleration limits)
    -> quaternion error P + shaped rate feed-forward -> body-rate PID + large FF
    -> lateral / longitudinal cyclic and tail rotor (+ collective-to-yaw feed-forward)   400 Hz

Channels (DESIGN 3): 0 lateral cyclic, 1 longitudinal cyclic (+ nose up), 2 tail (+ yaw right),
3 collective, 4 governor set-point; the signs of the body rates match the channels one to one.

Ground logic.  There is no RPM sensor, so the rotor counts as spooled H_RUNUP_TIME after arming.
On the ground (``ground`` setpoints, not yet spooled, or ``landed``) the collective sits at
H_COL_LAND_MIN, the lean target is level, the rate integrators leak to zero and the outer
integrators are held.  A ``trajectory`` above the ground lifts off through the normal altitude
loop; ``landed`` clears once the helicopter is H_TKOFF_HGT above its take-off point.  In ``land``,
once the descent stops while descent is still commanded (skids on the ground), the collective is
let down at H_LAND_COL_RATE; touchdown = |climb rate| < H_LAND_VZ with the thrust below
H_LAND_COL_FRAC of hover, held for H_LAND_DET_T.

Saturation flags: cyclic or pedal at its limit freezes that rate integrator (in the pushing
direction) and, for the cyclic, the horizontal velocity integrator; the tilt limit freezes the
velocity integrator; the collective at a limit freezes the climb integrator (and the horizontal
one at the upper limit).

Hooks for ACRO/STAB-like tests: ``rate_setpoint_override`` (p, q, r) rad/s replaces the attitude
loop, ``attitude_setpoint_override`` (roll, pitch, yaw) rad replaces the horizontal loops; the
altitude loop keeps flying the setpoint in both.

Offboard attitude (``attitude`` setpoints, PX4's SET_ATTITUDE_TARGET): the same two paths, from the
setpoint instead of the hooks. An attitude target (absolute: no hover roll trim is added, as PX4 flies
what it is sent) replaces the horizontal loops; a body-rate target replaces the attitude loop too (the
attitude targets follow the estimate, so leaving it is bumpless). A thrust replaces the altitude loop:
normalised thrust T (0..1, PX4's collective thrust) maps on the linear thrust model to
H_COL_ZERO_THRST + (hover - H_COL_ZERO_THRST) * T / MPC_THR_HOVER, so MPC_THR_HOVER (0.5) hovers at the
learned hover collective whatever the tilt (no tilt boost, as PX4 applies offboard thrust), limited
to H_COL_MIN..H_COL_MAX; the climb integrator is held at zero meanwhile. No thrust: the altitude
loop holds the altitude. On the ground before the rotor is spooled, nothing of it applies.
"""
import math

import numpy as np

from .. import kernels
from ..setpoint import Setpoint
from . import inner_loop
from .inner_loop import (S_COLLECTIVE, S_COLLECTIVE_CMD, S_NAN_SEEN, S_ON_GROUND, S_OUT, S_OUTER_DT, S_OVERRIDE,
                         S_OVERRIDE_P, S_RUN_TIME, S_SAT, S_SPOOLED, S_YAW_RATE_FF)

DEG = math.pi / 180.0
_HOLD = Setpoint("trajectory")          # no position, velocity or yaw: hold where we are
_LAND = Setpoint("land")                # descend here at MPC_LAND_SPEED
_L = kernels.layout
O_VEL_INT, O_VEL_ERR_PREV, O_VEL_D, O_VZ_INT, O_HOLD, O_HOLD_YAW, O_GROUND_DOWN = (
    _L(n) for n in ("O_VEL_INT", "O_VEL_ERR_PREV", "O_VEL_D", "O_VZ_INT", "O_HOLD", "O_HOLD_YAW", "O_GROUND_DOWN"))
O_LAND_MAYBE, O_FLYING, O_LANDED, O_HOVER_COL, O_MODE, O_POS_SP, O_VEL_SP, O_ACC_SP, O_N = (
    _L(n) for n in ("O_LAND_MAYBE", "O_FLYING", "O_LANDED", "O_HOVER_COL", "O_MODE", "O_POS_SP", "O_VEL_SP",
                    "O_ACC_SP", "O_N"))
O_SAT_TILT, O_SAT_COL_LOW, O_SAT_COL_HIGH = (_L(n) for n in ("O_SAT_TILT", "O_SAT_COL_LOW", "O_SAT_COL_HIGH"))
MODES = ("idle", "ground", "trajectory", "land")            # OM_* in kernels.h, in this order
_KIND = {name: _L(f"OM_{name.upper()}") for name in MODES}
assert [_KIND[m] for m in MODES] == [0, 1, 2, 3]
(HSP_KIND, HSP_TARGET, HSP_VEL, HSP_ACC, HSP_YAW, HSP_YAW_RATE, HSP_DESCENT_RATE, HSP_ATT_OVERRIDE, HSP_OVERRIDE,
 HSP_RATE_OVERRIDE, HSP_N) = (_L(n) for n in ("HSP_KIND", "HSP_TARGET", "HSP_VEL", "HSP_ACC", "HSP_YAW",
                                             "HSP_YAW_RATE", "HSP_DESCENT_RATE", "HSP_ATT_OVERRIDE", "HSP_OVERRIDE",
                                             "HSP_RATE_OVERRIDE", "HSP_N"))
# The outer loops' gains (kernels.h OG_*) from the parameter table (degrees to radians where marked).
_GAINS = (("OG_K_XY", "MPC_XY_P", 1), ("OG_VXY_P", "MPC_XY_VEL_P_ACC", 1), ("OG_VXY_I", "MPC_XY_VEL_I_ACC", 1),
          ("OG_VXY_D", "MPC_XY_VEL_D_ACC", 1), ("OG_VXY_I_LIM", "MPC_XY_VEL_I_LIM", 1),
          ("OG_ACC_HOR_MAX", "MPC_ACC_HOR_MAX", 1), ("OG_VXY_MAX", "MPC_XY_VEL_MAX", 1),
          ("OG_TILT_MAX", "MPC_TILTMAX_AIR", DEG), ("OG_K_Z", "MPC_Z_P", 1), ("OG_VZ_P", "MPC_Z_VEL_P_ACC", 1),
          ("OG_VZ_I", "MPC_Z_VEL_I_ACC", 1), ("OG_VZ_I_LIM", "MPC_Z_VEL_I_LIM", 1), ("OG_VZ_UP", "MPC_Z_VEL_MAX_UP", 1),
          ("OG_VZ_DN", "MPC_Z_VEL_MAX_DN", 1), ("OG_LAND_SPEED", "MPC_LAND_SPEED", 1),
          ("OG_LAND_CRAWL", "MPC_LAND_CRWL", 1), ("OG_LAND_SLOW_ALT", "H_LAND_SLOW_ALT", 1),
          ("OG_HOVER_LEARN", "H_HOVER_LEARN", 1), ("OG_HOVER_TC", "H_HOVER_TC", 1),
          ("OG_COL_ZERO", "H_COL_ZERO_THRST", 1), ("OG_COL_MIN", "H_COL_MIN", 1), ("OG_COL_MAX", "H_COL_MAX", 1),
          ("OG_COL_LAND_MIN", "H_COL_LAND_MIN", 1), ("OG_TKOFF_HGT", "H_TKOFF_HGT", 1), ("OG_LAND_VZ", "H_LAND_VZ", 1),
          ("OG_LAND_COL_FRAC", "H_LAND_COL_FRAC", 1), ("OG_LAND_DET_T", "H_LAND_DET_T", 1),
          ("OG_LAND_COL_RATE", "H_LAND_COL_RATE", 1), ("OG_ROLL_TRIM", "ATC_HOVR_ROL_TRM", DEG))
assert len(_GAINS) == _L("OG_N")
_GAIN_INDEX = [_L(og) for og, _, _ in _GAINS]
_NAN3 = (math.nan, math.nan, math.nan)
_ZERO3 = (0.0, 0.0, 0.0)


def _finite(x, default):
    """float(x) when it is a finite number, else default (None, NaN, inf, junk)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    return x if -1e9 < x < 1e9 else default


def _vector(vec, missing):
    """A setpoint vector as three finite floats, each component not given -> missing."""
    if vec is None:
        return (missing, missing, missing)
    if type(vec) is tuple and len(vec) == 3:        # the navigator's own: three plain floats, checked quickly
        a, b, c = vec
        if type(a) is float and type(b) is float and type(c) is float and \
                -1e9 < a < 1e9 and -1e9 < b < 1e9 and -1e9 < c < 1e9:
            return vec
    out = []
    for i in range(3):
        try:
            out.append(_finite(vec[i], missing))
        except (TypeError, IndexError, KeyError):
            out.append(missing)
    return tuple(out)


class SaturationFlags:
    """Which actuator or limit is saturated (as of the loops' last run): a view of their state."""

    def __init__(self, controller):
        self.c = controller

    roll = property(lambda self: int(self.c.inner[S_SAT]))
    pitch = property(lambda self: int(self.c.inner[S_SAT + 1]))
    yaw = property(lambda self: int(self.c.inner[S_SAT + 2]))
    tilt = property(lambda self: bool(self.c.outer[O_SAT_TILT]))
    collective_low = property(lambda self: bool(self.c.outer[O_SAT_COL_LOW]))
    collective_high = property(lambda self: bool(self.c.outer[O_SAT_COL_HIGH]))

    def __repr__(self):
        return (f"SaturationFlags(roll={self.roll}, pitch={self.pitch}, yaw={self.yaw}, "
                f"collective_low={self.collective_low}, collective_high={self.collective_high}, tilt={self.tilt})")


def _state(array, index, kind=float):
    """A property over a loops' state array (inner or outer)."""
    def get(self):
        return kind(getattr(self, array)[index])

    def put(self, value):
        getattr(self, array)[index] = float(value)
    return property(get, put)


def _optional_state(index):
    """A property over an outer-state entry that may be none (NaN in the array)."""
    def get(self):
        value = float(self.outer[index])
        return None if value != value else value

    def put(self, value):
        self.outer[index] = math.nan if value is None else float(value)
    return property(get, put)


class _Pair:
    """A list-like view of two entries of the outer state (vel_int, vel_d)."""

    def __init__(self, array, index):
        self.array, self.index = array, index

    def __getitem__(self, i):
        return float(self.array[self.index + i])

    def __setitem__(self, i, value):
        self.array[self.index + i] = value

    def __iter__(self):
        return iter(self.array[self.index:self.index + 2].tolist())

    def __len__(self):
        return 2


class HeliController:
    collective = _state("inner", S_COLLECTIVE)             # after the slew limit
    collective_cmd = _state("inner", S_COLLECTIVE_CMD)     # the outer loops' command
    yaw_rate_ff = _state("inner", S_YAW_RATE_FF)
    run_time_s = _state("inner", S_RUN_TIME)
    spooled = _state("inner", S_SPOOLED, bool)
    landed = _state("outer", O_LANDED, bool)
    flying = _state("outer", O_FLYING, bool)
    land_maybe = _state("outer", O_LAND_MAYBE, bool)
    hover_collective = _state("outer", O_HOVER_COL)
    vz_int = _state("outer", O_VZ_INT)
    ground_down = _optional_state(O_GROUND_DOWN)
    hold_yaw = _optional_state(O_HOLD_YAW)

    def __init__(self, params):
        self.params = params
        self.p = params.values
        self._dirty = True
        listeners = getattr(params, "listeners", None)
        if listeners is not None:
            listeners.append(self._param_changed)
        self.outputs = [0.0] * 16
        self.rate_setpoint_override = None
        self.attitude_setpoint_override = None
        self._sp_rates = None                  # an attitude setpoint's body rates, as of the last outer run
        self._sp_thrust = None                 # ... and its thrust
        self.inner = inner_loop.new_state()    # shaping, reference model, rate PID, targets (kernels.h S_*)
        self.outer = np.zeros(O_N)             # the outer loops' integrators, detectors, modes (O_*)
        self.og = np.zeros(len(_GAINS))        # their gains (OG_*)
        self.sp = np.zeros(HSP_N)              # the setpoint they fly, as numbers (HSP_*)
        self._bind()
        self.saturated = SaturationFlags(self)
        self.hover_collective = float(self.p["H_COL_HOVER"])
        self.reset()

    def _bind(self):
        self.inner_ptr, self.outer_ptr = kernels.pointer(self.inner), kernels.pointer(self.outer)
        self.og_ptr, self.sp_ptr = kernels.pointer(self.og), kernels.pointer(self.sp)
        if hasattr(self, "gains"):
            self.gains_ptr = kernels.pointer(self.gains)

    def __deepcopy__(self, memo):
        """A copy with its own arrays and pointers to them (tests fork a flight in mid-air)."""
        import copy
        clone = copy.copy(self)
        memo[id(self)] = clone
        for name, value in self.__dict__.items():
            if not name.endswith("_ptr") and name not in ("params", "p", "saturated"):
                setattr(clone, name, copy.deepcopy(value, memo))
        clone.params, clone.p = copy.deepcopy(self.params, memo), copy.deepcopy(self.p, memo)
        clone.saturated = SaturationFlags(clone)
        clone._bind()
        return clone

    # --- parameters ---------------------------------------------------------------------------------
    def _param_changed(self, name, value):
        self._dirty = True
        if name == "H_COL_HOVER":
            self.hover_collective = float(value)

    def reload_params(self):
        """Re-read the table (called automatically after ParamStore.set)."""
        self._dirty = True

    def _load_params(self):
        p = self.p
        self._dirty = False
        self.gains = inner_loop.gains_from_params(p, DEG)
        self.gains_ptr = kernels.pointer(self.gains)
        self.inner[inner_loop.S_DT_LAST] = math.nan           # the D-term gain is worked out again
        self.og[_GAIN_INDEX] = [p[name] * scale for _, name, scale in _GAINS]
        self.roll_trim = p["ATC_HOVR_ROL_TRM"] * DEG
        self.land_speed = p["MPC_LAND_SPEED"]
        self.hover_learn = int(p["H_HOVER_LEARN"])
        self.rsc_setpoint = p["H_RSC_SETPOINT"]
        self.outer_div = max(1, int(p["H_OUTER_DIV"]))

    # --- state ------------------------------------------------------------------------------------
    def reset(self):
        """Back to disarmed-on-the-ground: integrators, shaping, detectors and timers cleared (the
        learned hover collective stays)."""
        hover = self.hover_collective
        self.inner[:] = inner_loop.new_state()     # also the run-up clock, the targets, the collective
        o = self.outer
        o[:] = 0.0
        o[[O_VEL_ERR_PREV, O_VEL_ERR_PREV + 1, O_HOLD, O_HOLD + 1, O_HOLD + 2, O_HOLD_YAW, O_GROUND_DOWN]] = math.nan
        o[O_LANDED] = 1.0
        o[O_SAT_COL_LOW] = 0.0
        o[O_HOVER_COL] = hover
        self.collective = self.collective_cmd = self.p["H_COL_LAND_MIN"]
        self.cycle = 0
        self._sp_rates = self._sp_thrust = None

    def attitude_target(self):
        """(quaternion, body-rate set-point [rad/s], thrust 0..1) for ATTITUDE_TARGET: the shaped target
        the attitude loop tracks (the estimate's until it is seeded), the collective as thrust."""
        from ..frames import euler_to_quat
        s = self.inner
        shaped = s[inner_loop.S_SHAPED:inner_loop.S_SHAPED + 3] if s[inner_loop.S_SHAPED_VALID] else (0.0, 0.0, 0.0)
        rates = s[inner_loop.S_RATE_SP:inner_loop.S_RATE_SP + 3]
        thrust = max(0.0, min(1.0, (float(s[S_COLLECTIVE]) + 1.0) / 2.0))
        rates = [float(v) if math.isfinite(v) else 0.0 for v in rates]
        return list(euler_to_quat(*(float(v) for v in shaped))), rates, thrust

    @property
    def mode(self):
        return MODES[int(self.outer[O_MODE])]

    @property
    def vel_int(self):
        return _Pair(self.outer, O_VEL_INT)

    @vel_int.setter
    def vel_int(self, values):
        self.outer[O_VEL_INT:O_VEL_INT + 2] = values

    @property
    def pos_sp(self):
        return self.outer[O_POS_SP:O_POS_SP + 3].tolist()

    @property
    def vel_sp(self):
        return self.outer[O_VEL_SP:O_VEL_SP + 3].tolist()

    @property
    def acc_sp(self):
        return self.outer[O_ACC_SP:O_ACC_SP + 3].tolist()

    # --- entry point --------------------------------------------------------------------------------
    def wants_setpoint(self):
        """True when the next update runs the outer loops, the only ones that read the setpoint: the
        navigator need not run on the inner-loop-only cycles between (reference 7.6: guidance 50-100 Hz)."""
        return self.cycle + 1 >= self.outer_div or self.outer[O_MODE] == 0 or self._dirty

    def update(self, sp, est, dt):
        """One cycle (a sensor sample from the plant link): the Python part, then the inner loops."""
        out = self.outputs
        if not self.start_cycle(sp, est, dt):
            return out
        kernels.heli_inner(self.inner_ptr, self.gains_ptr, est.ptr, self.inner[inner_loop.S_DT_LAST])
        self.inner_cycles_done(0)
        out[0:4] = self.inner[S_OUT:S_OUT + 4].tolist()
        out[4] = self.rsc_setpoint
        return out

    def start_cycle(self, sp, est, dt):
        """A cycle's Python part: parameters, what the setpoint asks for, the cycle's start (compiled:
        cycle length, run-up clock), the outer loops when due, and the inner loops' inputs. Returns
        False when idle (outputs zeroed, no inner loops); else the inner loops are to run next, for
        this cycle and up to inner_cycles_left() - 1 more (which begin in the compiled loop)."""
        if self._dirty:
            self._load_params()
        kind = getattr(sp, "kind", None)
        landed = self.outer[O_LANDED] != 0.0
        offboard = None
        if kind == "attitude":                     # the outer loops hold what the attitude leaves to them
            offboard, sp, kind = sp, _HOLD, "trajectory"
        if kind not in ("ground", "trajectory", "land"):
            if kind == "idle" or landed:
                self._idle(self.outputs)
                return False
            sp, kind = _HOLD, "trajectory"         # no usable setpoint in flight: hold, never cut the motor
        if kind == "ground" and not landed:
            sp, kind = _LAND, "land"               # 'ground' while airborne: come down, do not drop
        if not est.attitude_ok and landed:
            kind = "ground"
        kernels.heli_begin_cycle(self.inner_ptr, self.gains_ptr, dt)
        self.cycle += 1
        if self.cycle >= self.outer_div or self.outer[O_MODE] == 0:
            self.cycle = 0
            inner = self.inner
            self._setpoint_numbers(sp, kind, offboard if kind == "trajectory" else None, est)
            kernels.heli_outer(self.outer_ptr, self.inner_ptr, self.og_ptr, est.ptr, self.sp_ptr,
                               float(inner[S_OUTER_DT]))
            inner[S_OUTER_DT] = 0.0
            if offboard is not None:
                # What the outer loops held for the attitude (position, heading) is stale once it ends:
                # whatever holds next holds it from where the vehicle is then.
                self.outer[[O_HOLD, O_HOLD + 1, O_HOLD + 2, O_HOLD_YAW]] = math.nan
                if self._sp_thrust is not None and self.outer[O_MODE] == _KIND["trajectory"]:
                    self._thrust_to_collective(self._sp_thrust)
        self._inner_inputs()
        return True

    def collective_for_thrust(self, thrust):
        """PX4's normalised collective thrust (0..1) as collective, on the linear thrust model about
        the learned hover collective (module doc)."""
        p, c0 = self.p, self.p["H_COL_ZERO_THRST"]
        thrust = min(max(thrust, 0.0), 1.0)
        col = c0 + (float(self.outer[O_HOVER_COL]) - c0) * thrust / max(p["MPC_THR_HOVER"], 0.05)
        return min(max(col, p["H_COL_MIN"]), p["H_COL_MAX"])

    def _thrust_to_collective(self, thrust):
        """An offboard thrust replaces the altitude loop's collective (after it ran: its detectors keep
        working on the collective flown); its climb integrator and altitude hold start afresh after."""
        col = self.collective_for_thrust(thrust)
        o = self.outer
        self.inner[S_COLLECTIVE_CMD] = col
        o[O_VZ_INT] = 0.0
        o[O_SAT_COL_LOW] = col <= self.p["H_COL_MIN"]
        o[O_SAT_COL_HIGH] = col >= self.p["H_COL_MAX"]

    def _setpoint_numbers(self, sp, kind, offboard=None, est=None):
        """What the outer loops fly, sanitised: any axis may be None, NaN or junk (-> not given).
        offboard: an ``attitude`` setpoint whose attitude or rates replace the horizontal loops."""
        nan = math.nan
        if kind == "land":
            target, vel = _vector(sp.target_ned, nan), _vector(sp.target_velocity_ned, nan)
            acc, yaw_rate = _ZERO3, 0.0
            descent = _finite(getattr(sp, "descent_rate_m_s", None), self.land_speed)
        elif kind == "trajectory":
            target, vel, acc = _vector(sp.target_ned, nan), _vector(sp.velocity_ned, nan), _vector(sp.accel_ned, 0.0)
            yaw_rate, descent = _finite(getattr(sp, "yaw_rate_rad_s", 0.0), 0.0), nan
        else:
            target = vel = _NAN3
            acc, yaw_rate, descent = _ZERO3, 0.0, nan
        override = self.attitude_setpoint_override
        rates = thrust = None
        if offboard is not None:
            rates = getattr(offboard, "body_rates_rad_s", None)
            rates = None if rates is None else _vector(rates, 0.0)
            attitude = getattr(offboard, "attitude_rad", None)
            if rates is not None or attitude is None:
                # body rates (or nothing usable): the attitude targets follow the vehicle
                attitude = tuple(float(v) for v in est.euler) if est is not None else (0.0, 0.0, nan)
            override = attitude
            thrust = _finite(getattr(offboard, "thrust", None), None)
        self._sp_rates, self._sp_thrust = rates, thrust
        if override is None:
            att = (0.0, 0.0, 0.0, 0.0)
        else:
            att = (1.0, _finite(override[0], 0.0), _finite(override[1], 0.0), _finite(override[2], nan))
        rate_override = self.rate_setpoint_override is not None or rates is not None
        self.sp[:] = (_KIND[kind], *target, *vel, *acc, _finite(getattr(sp, "yaw_rad", None), nan), yaw_rate,
                      descent, *att, 1.0 if rate_override else 0.0)

    def inner_cycles_left(self):
        """Cycles the inner loops may run, this one included, before the outer loops are due."""
        return max(1, self.outer_div - self.cycle)

    def inner_cycles_done(self, begun_elsewhere):
        """After the inner loops ran: the cycle start_cycle began, and begun_elsewhere more that the
        compiled loop began itself (they count toward the outer loops' next run)."""
        self.cycle += begun_elsewhere
        if self.inner[S_NAN_SEEN]:
            self.inner[S_NAN_SEEN] = 0.0
            self._recover()

    def _idle(self, out):
        if self.outer[O_MODE] != 0:
            if self.hover_learn == 2 and not self.flying and hasattr(self.params, "set"):
                value = round(min(max(self.hover_collective, 0.1), 0.9), 4)
                if abs(value - self.p["H_COL_HOVER"]) > 1e-3:
                    self.params.set("H_COL_HOVER", value)
            self.reset()
        for i in range(5):
            out[i] = 0.0
        return out

    def _inner_inputs(self):
        """What the inner loops hold until the outer loops run again, besides the attitude targets."""
        inner, o = self.inner, self.outer
        inner[S_ON_GROUND] = 1.0 if o[O_LANDED] or o[O_LAND_MAYBE] else 0.0
        override = self.rate_setpoint_override
        if self._sp_rates is not None:             # an offboard body-rate target, once the rotor flies
            override = self._sp_rates if o[O_MODE] == _KIND["trajectory"] else None
        if override is None:
            if inner[S_OVERRIDE]:
                inner[S_OVERRIDE] = 0.0
                inner[S_OVERRIDE_P:S_OVERRIDE_P + 3] = 0.0
        else:
            inner[S_OVERRIDE] = 1.0
            inner[S_OVERRIDE_P:S_OVERRIDE_P + 3] = [_finite(override[i], 0.0) for i in range(3)]

    def _recover(self):
        """A NaN reached an output (a NaN estimate or parameter): the compiled loop cleared its states
        (its output is 0); clear the outer loops' too."""
        o = self.outer
        o[O_VEL_INT:O_VEL_INT + 2] = 0.0
        o[O_VEL_ERR_PREV:O_VEL_ERR_PREV + 2] = math.nan
        o[O_VEL_D:O_VEL_D + 2] = 0.0
        if not o[O_VZ_INT] == o[O_VZ_INT]:
            o[O_VZ_INT] = 0.0
