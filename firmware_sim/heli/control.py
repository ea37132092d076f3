"""Single-rotor helicopter control: the ArduPilot-TradHeli / PX4-multicopter cascade (reference
vehicle-dynamics.md 2.2, 7.1, 7.2, 7.6), at 400 Hz; the inner loops are compiled (inner_loop.py,
firmware_sim/c/heli_inner.c).

  position P -> velocity PID (+ velocity and acceleration feed-forward) -> acceleration
    -> lean angles (tilt limit, hover roll trim)                          } outer, every H_OUTER_DIV
  altitude P -> climb-rate PI -> acceleration -> collective               } cycles (100 Hz)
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
"""
import math

from .. import kernels
from ..setpoint import Setpoint
from . import inner_loop
from .inner_loop import (S_ATT_PITCH, S_ATT_ROLL, S_ATT_YAW, S_COLLECTIVE, S_COLLECTIVE_CMD, S_NAN_SEEN,
                         S_ON_GROUND, S_OUT, S_OUTER_DT, S_OVERRIDE, S_OVERRIDE_P, S_RUN_TIME, S_SAT, S_SPOOLED,
                         S_YAW_RATE_FF)

GRAVITY = 9.80665
DEG = math.pi / 180.0
_sqrt, _sin, _cos, _atan, _atan2 = math.sqrt, math.sin, math.cos, math.atan, math.atan2
_HOLD = Setpoint("trajectory")          # no position, velocity or yaw: hold where we are
_LAND = Setpoint("land")                # descend here at MPC_LAND_SPEED


def _finite(x, default):
    """float(x) when it is a finite number, else default (None, NaN, inf, junk)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    return x if -1e9 < x < 1e9 else default


def _axis(vec, i):
    """Component i of a setpoint vector as a finite float, or None."""
    if vec is None:
        return None
    try:
        return _finite(vec[i], None)
    except (TypeError, IndexError, KeyError):
        return None


def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class SaturationFlags:
    """Which actuator or limit is saturated (the rate outputs as of the outer loops' last run)."""
    __slots__ = ("roll", "pitch", "yaw", "collective_low", "collective_high", "tilt")

    def __init__(self):
        self.clear()

    def clear(self):
        self.roll = self.pitch = self.yaw = 0          # +1 / -1: limited in that direction
        self.collective_low = self.collective_high = False
        self.tilt = False

    def __repr__(self):
        return (f"SaturationFlags(roll={self.roll}, pitch={self.pitch}, yaw={self.yaw}, "
                f"collective_low={self.collective_low}, collective_high={self.collective_high}, tilt={self.tilt})")


def _inner_value(index, kind=float):
    """A property over the inner loops' state array (the outer loops' targets, the collective, the
    rotor's run-up clock: both layers read them)."""
    return property(lambda self: kind(self.inner[index]),
                    lambda self, value: self.inner.__setitem__(index, float(value)))


class HeliController:
    collective = _inner_value(S_COLLECTIVE)             # after the slew limit
    collective_cmd = _inner_value(S_COLLECTIVE_CMD)     # the outer loops' command
    yaw_rate_ff = _inner_value(S_YAW_RATE_FF)
    run_time_s = _inner_value(S_RUN_TIME)
    spooled = _inner_value(S_SPOOLED, bool)

    def __init__(self, params):
        self.params = params
        self.p = params.values
        self._dirty = True
        listeners = getattr(params, "listeners", None)
        if listeners is not None:
            listeners.append(self._param_changed)
        self.outputs = [0.0] * 16
        self.saturated = SaturationFlags()
        self.rate_setpoint_override = None
        self.attitude_setpoint_override = None
        self.hover_collective = float(self.p["H_COL_HOVER"])
        self.inner = inner_loop.new_state()    # shaping, reference model, rate PID, targets (kernels.h S_*)
        self.inner_ptr = kernels.pointer(self.inner)
        self.reset()

    def __deepcopy__(self, memo):
        """A copy with its own arrays and pointers to them (tests fork a flight in mid-air)."""
        import copy
        clone = copy.copy(self)
        memo[id(self)] = clone
        for name, value in self.__dict__.items():
            if name not in ("inner_ptr", "gains_ptr", "params", "p"):
                setattr(clone, name, copy.deepcopy(value, memo))
        clone.params, clone.p = copy.deepcopy(self.params, memo), copy.deepcopy(self.p, memo)
        clone.inner_ptr = kernels.pointer(clone.inner)
        if hasattr(self, "gains"):
            clone.gains_ptr = kernels.pointer(clone.gains)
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
        self.roll_trim = p["ATC_HOVR_ROL_TRM"] * DEG
        self.k_xy = p["MPC_XY_P"]
        self.k_vxy = (p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_I_LIM"])
        self.acc_hor_max = p["MPC_ACC_HOR_MAX"]
        self.vxy_max = p["MPC_XY_VEL_MAX"]
        self.tilt_max = p["MPC_TILTMAX_AIR"] * DEG
        self.k_z = p["MPC_Z_P"]
        self.k_vz = (p["MPC_Z_VEL_P_ACC"], p["MPC_Z_VEL_I_ACC"], p["MPC_Z_VEL_I_LIM"])
        self.vz_up, self.vz_dn = p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        self.land_speed, self.land_crawl, self.land_slow_alt = p["MPC_LAND_SPEED"], p["MPC_LAND_CRWL"], p["H_LAND_SLOW_ALT"]
        self.hover_learn, self.hover_tc = int(p["H_HOVER_LEARN"]), p["H_HOVER_TC"]
        self.col_zero, self.col_min, self.col_max = p["H_COL_ZERO_THRST"], p["H_COL_MIN"], p["H_COL_MAX"]
        self.col_land_min = p["H_COL_LAND_MIN"]
        self.rsc_setpoint = p["H_RSC_SETPOINT"]
        self.tkoff_hgt = p["H_TKOFF_HGT"]
        self.land_vz, self.land_col_frac, self.land_det_t = p["H_LAND_VZ"], p["H_LAND_COL_FRAC"], p["H_LAND_DET_T"]
        self.land_col_rate = p["H_LAND_COL_RATE"]
        self.outer_div = max(1, int(p["H_OUTER_DIV"]))

    # --- state ------------------------------------------------------------------------------------
    def reset(self):
        """Back to disarmed-on-the-ground: integrators, shaping, detectors and timers cleared."""
        self.landed = True
        self.saturated.clear()
        self.inner[:] = inner_loop.new_state()     # also the run-up clock, the targets, the collective
        self.vel_int = [0.0, 0.0]
        self.vel_err_prev = None
        self.vel_d = [0.0, 0.0]
        self.vz_int = 0.0
        self.collective = self.p["H_COL_LAND_MIN"]
        self.collective_cmd = self.collective
        self.hold_ned = [None, None, None]     # captured position for uncontrolled axes
        self.hold_yaw = None
        self.ground_down = None                # down coordinate of the surface we stand on / took off from
        self.land_timer = 0.0
        self.land_maybe = False
        self.descent_time = 0.0
        self.flying = False
        self.mode = "idle"
        self.cycle = 0
        self.pos_sp = [0.0, 0.0, 0.0]          # diagnostics: last position / velocity targets
        self.vel_sp = [0.0, 0.0, 0.0]
        self.acc_sp = [0.0, 0.0, 0.0]

    # --- entry point --------------------------------------------------------------------------------
    def wants_setpoint(self):
        """True when the next update runs the outer loops, the only ones that read the setpoint: the
        navigator need not run on the inner-loop-only cycles between (reference 7.6: guidance 50-100 Hz)."""
        return self.cycle + 1 >= self.outer_div or self.mode == "idle" or self._dirty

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
        if kind not in ("ground", "trajectory", "land"):
            if kind == "idle" or self.landed:
                self._idle(self.outputs)
                return False
            sp, kind = _HOLD, "trajectory"         # no usable setpoint in flight: hold, never cut the motor
        if kind == "ground" and not self.landed:
            sp, kind = _LAND, "land"               # 'ground' while airborne: come down, do not drop
        if not est.attitude_ok and self.landed:
            kind = "ground"
        kernels.heli_begin_cycle(self.inner_ptr, self.gains_ptr, dt)
        self.cycle += 1
        if self.cycle >= self.outer_div or self.mode == "idle":
            self.cycle = 0
            inner = self.inner
            self._outer(sp, kind, est, float(inner[S_OUTER_DT]))
            inner[S_OUTER_DT] = 0.0
        self._inner_inputs()
        return True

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
        if self.mode != "idle":
            if self.hover_learn == 2 and self.flying is False and hasattr(self.params, "set"):
                value = round(min(max(self.hover_collective, 0.1), 0.9), 4)
                if abs(value - self.p["H_COL_HOVER"]) > 1e-3:
                    self.params.set("H_COL_HOVER", value)
            hover = self.hover_collective
            self.reset()
            self.hover_collective = hover
        for i in range(5):
            out[i] = 0.0
        return out

    # --- outer loops (H_OUTER_DIV) ------------------------------------------------------------------
    def _outer(self, sp, kind, est, dt):
        sat, inner = self.saturated, self.inner      # the inner loops' output limits, as of their last cycle
        sat.roll, sat.pitch, sat.yaw = int(inner[S_SAT]), int(inner[S_SAT + 1]), int(inner[S_SAT + 2])
        pos, vel = est.pos, est.vel
        yaw = est.euler[2]
        if self.ground_down is None:
            self.ground_down = pos[2]
        on_ground = kind == "ground" or not self.spooled or (kind == "land" and self.landed)
        if on_ground:
            self._ground(est)
            return
        self.mode = kind
        if self.landed and self.flying:                    # was flying, touched down in a trajectory
            self.flying = False
        # ---- targets, sanitised: any axis may be None, NaN or missing -------------------------------
        hold = self.hold_ned
        if kind == "land":
            tgt_n, tgt_e = _axis(sp.target_ned, 0), _axis(sp.target_ned, 1)
            ff_n, ff_e = _axis(sp.target_velocity_ned, 0), _axis(sp.target_velocity_ned, 1)
            surface = _axis(sp.target_ned, 2)
            if surface is None:
                surface = self.ground_down
            rate = _finite(getattr(sp, "descent_rate_m_s", None), self.land_speed)
            rate = min(max(rate, 0.05), self.vz_dn)
            if surface - pos[2] < self.land_slow_alt:   # last metre: slow down for the touchdown
                rate = min(rate, self.land_crawl)
            tgt_d, ff_d = None, rate
            acc_ff_n = acc_ff_e = acc_ff_d = 0.0
            yaw_sp = _finite(getattr(sp, "yaw_rad", None), None)
            yaw_rate_ff = 0.0
        else:
            target, velocity, accel = sp.target_ned, sp.velocity_ned, sp.accel_ned
            tgt_n, tgt_e, tgt_d = _axis(target, 0), _axis(target, 1), _axis(target, 2)
            ff_n, ff_e, ff_d = _axis(velocity, 0), _axis(velocity, 1), _axis(velocity, 2)
            acc_ff_n, acc_ff_e, acc_ff_d = _axis(accel, 0) or 0.0, _axis(accel, 1) or 0.0, _axis(accel, 2) or 0.0
            yaw_sp = _finite(getattr(sp, "yaw_rad", None), None)
            yaw_rate_ff = _finite(getattr(sp, "yaw_rate_rad_s", 0.0), 0.0)
        # An axis with neither position nor velocity holds the position where it lost both.
        targets = [tgt_n, tgt_e, tgt_d]
        vffs = [ff_n, ff_e, ff_d]
        for i in (0, 1, 2):
            if targets[i] is not None or vffs[i] is not None:
                hold[i] = None
            elif hold[i] is None:
                hold[i] = pos[i]
            if targets[i] is None and vffs[i] is None:
                targets[i] = hold[i]
        landed = self.landed
        if landed:                                        # on the skids: nothing horizontal yet
            targets[0] = targets[1] = None
            vffs[0] = vffs[1] = 0.0
            acc_ff_n = acc_ff_e = 0.0

        # ---- vertical: altitude -> climb rate -> acceleration -> collective -------------------------
        if targets[2] is not None:
            vz_sp = self.k_z * (targets[2] - pos[2]) + (vffs[2] or 0.0)
        else:
            vz_sp = vffs[2] or 0.0
        vz_sp = min(max(vz_sp, -self.vz_up), self.vz_dn)
        zkp, zki, z_ilim = self.k_vz
        vz_err = vz_sp - vel[2]
        if not landed and not self.land_maybe:
            if not ((sat.collective_high and vz_err < 0.0) or (sat.collective_low and vz_err > 0.0)):
                self.vz_int = min(max(self.vz_int + zki * vz_err * dt, -z_ilim), z_ilim)
        az_sp = zkp * vz_err + self.vz_int + acc_ff_d          # NED down acceleration
        # ---- horizontal: position -> velocity -> acceleration -> lean angles ------------------------
        vn_sp = (vffs[0] or 0.0) + (self.k_xy * (targets[0] - pos[0]) if targets[0] is not None else 0.0)
        ve_sp = (vffs[1] or 0.0) + (self.k_xy * (targets[1] - pos[1]) if targets[1] is not None else 0.0)
        speed = _sqrt(vn_sp * vn_sp + ve_sp * ve_sp)
        if speed > self.vxy_max:
            vn_sp *= self.vxy_max / speed
            ve_sp *= self.vxy_max / speed
        kp, ki, kd, i_lim = self.k_vxy
        en, ee = vn_sp - vel[0], ve_sp - vel[1]
        prev = self.vel_err_prev
        vd = self.vel_d
        if prev is not None and dt > 0.0:
            a = dt / (dt + 1.0 / (2.0 * math.pi * 5.0))     # 5 Hz D filter, as ArduPilot's PSC D
            vd[0] += a * ((en - prev[0]) / dt - vd[0])
            vd[1] += a * ((ee - prev[1]) / dt - vd[1])
        self.vel_err_prev = (en, ee)
        freeze_xy = landed or self.land_maybe or sat.tilt or sat.collective_high or sat.roll or sat.pitch
        vi = self.vel_int
        if not freeze_xy:
            vi[0] = min(max(vi[0] + ki * en * dt, -i_lim), i_lim)
            vi[1] = min(max(vi[1] + ki * ee * dt, -i_lim), i_lim)
        an_sp = kp * en + vi[0] + kd * vd[0] + acc_ff_n
        ae_sp = kp * ee + vi[1] + kd * vd[1] + acc_ff_e
        acc = _sqrt(an_sp * an_sp + ae_sp * ae_sp)
        if acc > self.acc_hor_max:
            an_sp *= self.acc_hor_max / acc
            ae_sp *= self.acc_hor_max / acc
        if landed or self.land_maybe:
            an_sp = ae_sp = 0.0
        # ---- heading ---------------------------------------------------------------------------------
        if yaw_sp is None:
            if self.hold_yaw is None:
                self.hold_yaw = yaw
            if yaw_rate_ff:
                self.hold_yaw = _wrap(self.hold_yaw + yaw_rate_ff * dt)
            yaw_sp = self.hold_yaw
        else:
            self.hold_yaw = None
        if landed:
            yaw_sp = yaw                                   # no pirouette on the skids
            yaw_rate_ff = 0.0
        # ---- acceleration -> lean angles (in the heading frame) and collective ----------------------
        # The lean angles are resolved in the heading the helicopter HAS: resolved in the heading it
        # is asked to turn to, the disc would push the wrong way for as long as the turn lasts.
        cy, sy = _cos(yaw), _sin(yaw)
        a_fwd = cy * an_sp + sy * ae_sp
        a_rgt = -sy * an_sp + cy * ae_sp
        lift = GRAVITY - az_sp                             # specific force the disc must give, up
        if lift < 0.2 * GRAVITY:
            lift = 0.2 * GRAVITY                           # never command a dive to get a push down
        pitch = _atan(-a_fwd / lift)
        roll = _atan(a_rgt * _cos(pitch) / lift)
        tilt_max = self.tilt_max
        tilt = _sqrt(roll * roll + pitch * pitch)
        sat.tilt = tilt > tilt_max
        if sat.tilt:
            roll *= tilt_max / tilt
            pitch *= tilt_max / tilt
        hover = self.hover_collective
        col_zero = self.col_zero
        if landed or self.land_maybe:
            # Take-off: the hover roll trim comes in with the thrust, so the disc is tilted right
            # as the skids unload instead of the tail rotor dragging the helicopter left.
            scale = min(max((self.collective - col_zero) / max(hover - col_zero, 0.05), 0.0), 1.0)
        else:
            scale = 1.0
        roll += self.roll_trim * scale
        override = self.attitude_setpoint_override
        if override is not None:
            r_o, p_o, y_o = _finite(override[0], 0.0), _finite(override[1], 0.0), _finite(override[2], yaw)
            roll, pitch, yaw_sp = r_o, p_o, y_o
            yaw_rate_ff = 0.0
            vi[0] *= 1.0 - min(dt, 1.0)
            vi[1] *= 1.0 - min(dt, 1.0)
        inner[S_ATT_ROLL], inner[S_ATT_PITCH], inner[S_ATT_YAW] = roll, pitch, yaw_sp
        inner[S_YAW_RATE_FF] = yaw_rate_ff
        # Collective: linear thrust model about the hover point, boosted for the actual tilt.
        qw, qx, qy, qz = est.q
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)         # R33: body z vs vertical
        if cos_tilt < 0.5:
            cos_tilt = 0.5
        col = col_zero + (hover - col_zero) * lift / (GRAVITY * cos_tilt)
        col_min = self.col_min
        if self.land_maybe:
            # On the skids in a landing: let the collective down instead of waiting for the
            # integrator; the climb integrator follows so a bounce resumes the loop smoothly.
            col = min(self.collective_cmd - self.land_col_rate * dt, col)
            col_min = self.col_land_min
        col_lo, col_hi = col_min, self.col_max
        sat.collective_low = col <= col_lo
        sat.collective_high = col >= col_hi
        col = col_lo if col < col_lo else (col_hi if col > col_hi else col)
        if self.land_maybe:
            # keep the integrator consistent with the let-down collective
            lift_now = (col - col_zero) * GRAVITY * cos_tilt / max(hover - col_zero, 0.05)
            self.vz_int = min(max(GRAVITY - lift_now - zkp * vz_err, -z_ilim), z_ilim)
        self.collective_cmd = col
        # ---- diagnostics -------------------------------------------------------------------------------
        ps = self.pos_sp
        ps[0], ps[1], ps[2] = targets[0] if targets[0] is not None else pos[0], \
            targets[1] if targets[1] is not None else pos[1], targets[2] if targets[2] is not None else pos[2]
        vs = self.vel_sp
        vs[0], vs[1], vs[2] = vn_sp, ve_sp, vz_sp
        ac = self.acc_sp
        ac[0], ac[1], ac[2] = an_sp, ae_sp, az_sp
        # ---- detectors: take-off, touchdown, hover learning -----------------------------------------
        vz = vel[2]
        if landed:
            height = self.ground_down - pos[2]
            if height > self.tkoff_hgt or (height > 0.5 * self.tkoff_hgt and vz < -0.3):
                self.landed = False
                self.flying = True
                self.vz_int = min(max(-(self.collective - hover) * GRAVITY / max(hover - col_zero, 0.05), -z_ilim), z_ilim)
        else:
            # Skids on the ground in a landing: the descent had been established and has stopped
            # although it is still commanded.
            descending_cmd = vz_sp > 0.5 * self.land_crawl
            slow = min(vz_sp, self.land_crawl)
            if kind != "land" or not descending_cmd:
                self.descent_time = 0.0
            elif vz > 0.7 * slow:
                self.descent_time += dt
            if self.descent_time > 0.5 and vz < 0.5 * slow:
                self.land_maybe = True
            elif vz > 2.0 * self.land_vz or not descending_cmd:
                self.land_maybe = False
            thrust_frac = (self.collective - col_zero) / max(hover - col_zero, 0.05)
            if abs(vz) < self.land_vz and thrust_frac < self.land_col_frac:
                self.land_timer += dt
                if self.land_timer >= self.land_det_t:
                    self._touchdown(pos)
            else:
                self.land_timer = 0.0
            if (self.hover_learn and not self.land_maybe and abs(vffs[2] or 0.0) < 0.05 and abs(vz) < 0.6
                    and override is None and self.rate_setpoint_override is None):
                roll_now, pitch_now = est.euler[0], est.euler[1]
                if abs(roll_now - self.roll_trim) < 5 * DEG and abs(pitch_now) < 5 * DEG:
                    learned = hover + dt / (dt + self.hover_tc) * (self.collective - hover)
                    self.hover_collective = min(max(learned, 0.1), 0.9)

    def _touchdown(self, pos):
        self.landed = True
        self.flying = False
        self.land_maybe = False
        self.land_timer = 0.0
        self.ground_down = pos[2]
        self.vz_int = 0.0
        self.vel_int[0] = self.vel_int[1] = 0.0

    def _ground(self, est):
        """Armed on the ground: level skids, collective at the ground stop, integrators held."""
        self.mode = "ground"
        self.landed = True
        self.flying = False
        self.land_maybe = False
        self.land_timer = 0.0
        pos = est.pos
        g = self.ground_down
        self.ground_down = pos[2] if g is None else g + 0.05 * (pos[2] - g)   # follows a moving deck
        self.hold_ned[0] = self.hold_ned[1] = self.hold_ned[2] = None
        self.hold_yaw = None
        self.vz_int = 0.0
        self.vel_int[0] = self.vel_int[1] = 0.0
        self.vel_err_prev = None
        inner = self.inner
        inner[S_ATT_ROLL], inner[S_ATT_PITCH], inner[S_ATT_YAW] = 0.0, 0.0, est.euler[2]
        inner[S_YAW_RATE_FF] = 0.0
        self.collective_cmd = self.col_land_min
        sat = self.saturated
        sat.tilt = sat.collective_high = False
        sat.collective_low = True

    # --- inner loops (every cycle) ------------------------------------------------------------------
    def _inner_inputs(self):
        """What the inner loops hold until the outer loops run again, besides the attitude targets."""
        inner = self.inner
        inner[S_ON_GROUND] = 1.0 if self.landed or self.land_maybe else 0.0
        override = self.rate_setpoint_override
        if override is None:
            inner[S_OVERRIDE] = 0.0
            inner[S_OVERRIDE_P:S_OVERRIDE_P + 3] = 0.0
        else:
            inner[S_OVERRIDE] = 1.0
            inner[S_OVERRIDE_P:S_OVERRIDE_P + 3] = [_finite(override[i], 0.0) for i in range(3)]

    def _recover(self):
        """A NaN reached an output (a NaN estimate or parameter): the compiled loop cleared its states
        (its output is 0); clear the outer loops' too."""
        self.vel_int = [0.0, 0.0]
        self.vel_err_prev = None
        self.vel_d = [0.0, 0.0]
        if not self.vz_int == self.vz_int:
            self.vz_int = 0.0
