"""Single-rotor helicopter control: the ArduPilot-TradHeli / PX4-multicopter cascade (reference
vehicle-dynamics.md 2.2, 7.1, 7.2, 7.6), written for a 400 Hz pure-Python loop.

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

from ..setpoint import Setpoint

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


def _sqrt_rate(err, k, accel):
    """ArduPilot-style square-root controller: rate toward err, linear (gain k) near zero and
    limited so that the target can still stop at accel."""
    if accel <= 0.0:
        return k * err
    linear = accel / (k * k)
    if err > linear:
        return _sqrt(2.0 * accel * (err - 0.5 * linear))
    if err < -linear:
        return -_sqrt(2.0 * accel * (-err - 0.5 * linear))
    return k * err


class SaturationFlags:
    """Which actuator or limit is saturated this cycle (read by outer loops and by logs)."""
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


class HeliController:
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
        self.reset()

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
        self._dt_last = None
        self.k_rate = ((p["MC_ROLLRATE_P"], p["MC_ROLLRATE_I"], p["MC_ROLLRATE_D"], p["MC_ROLLRATE_FF"], p["MC_RR_INT_LIM"]),
                       (p["MC_PITCHRATE_P"], p["MC_PITCHRATE_I"], p["MC_PITCHRATE_D"], p["MC_PITCHRATE_FF"], p["MC_PR_INT_LIM"]),
                       (p["MC_YAWRATE_P"], p["MC_YAWRATE_I"], p["MC_YAWRATE_D"], p["MC_YAWRATE_FF"], p["MC_YR_INT_LIM"]))
        self.rate_max = (p["MC_ROLLRATE_MAX"] * DEG, p["MC_PITCHRATE_MAX"] * DEG, p["MC_YAWRATE_MAX"] * DEG)
        self.k_att = (p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"])
        self.d_cutoff_hz = p["MC_DTERM_CUTOFF"]
        w = 2.0 * math.pi * p["H_RAT_REF_HZ"]
        self.ref_w2, self.ref_2zw = w * w, 2.0 * w          # critically damped
        w_r, w_p = 2.0 * math.pi * p["H_RLL_FB_HZ"], 2.0 * math.pi * p["H_PIT_FB_HZ"]
        self.ff_c1 = (2.0 * p["H_RLL_FB_ZETA"] / w_r, 2.0 * p["H_PIT_FB_ZETA"] / w_p, p["H_YAW_TAU"])
        self.ff_c2 = (1.0 / (w_r * w_r), 1.0 / (w_p * w_p), 0.0)
        self.input_tc = p["ATC_INPUT_TC"]
        self.i_freeze_rate = p["H_RAT_I_FRZ"] * DEG
        self.accel_max = (p["ATC_ACCEL_R_MAX"] * DEG, p["ATC_ACCEL_P_MAX"] * DEG, p["ATC_ACCEL_Y_MAX"] * DEG)
        self.yaw_rate_auto = p["MPC_YAWRAUTO_MAX"] * DEG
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
        self.col_land_min, self.col_slew = p["H_COL_LAND_MIN"], p["H_COL_SLEW"]
        self.col2yaw, self.yaw_trim = p["H_COL2YAW"], p["H_YAW_TRIM"]
        self.rsc_setpoint, self.runup_time = p["H_RSC_SETPOINT"], p["H_RUNUP_TIME"]
        self.i_leak, self.tkoff_hgt = p["H_RAT_I_LEAK"], p["H_TKOFF_HGT"]
        self.land_vz, self.land_col_frac, self.land_det_t = p["H_LAND_VZ"], p["H_LAND_COL_FRAC"], p["H_LAND_DET_T"]
        self.land_col_rate = p["H_LAND_COL_RATE"]
        self.outer_div = max(1, int(p["H_OUTER_DIV"]))

    # --- state ------------------------------------------------------------------------------------
    def reset(self):
        """Back to disarmed-on-the-ground: integrators, shaping, detectors and timers cleared."""
        self.landed = True
        self.spooled = False
        self.run_time_s = 0.0
        self.saturated.clear()
        self.rate_int = [0.0, 0.0, 0.0]
        self.rate_d = [0.0, 0.0, 0.0]          # filtered derivative of the measured rates
        self.rate_prev = None
        self.rate_sp = [0.0, 0.0, 0.0]
        self.rate_ref = [0.0, 0.0, 0.0]        # reference-model state: rate and its derivative
        self.rate_refd = [0.0, 0.0, 0.0]
        self.shaped = None                     # [roll, pitch, yaw] of the shaped attitude target
        self.shaped_rate = [0.0, 0.0, 0.0]     # its Euler-angle rates
        self.att_des = [0.0, 0.0, 0.0]         # outer loops' attitude target (roll, pitch, yaw)
        self.yaw_rate_ff = 0.0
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
        self.outer_dt = 0.0
        self.pos_sp = [0.0, 0.0, 0.0]          # diagnostics: last position / velocity targets
        self.vel_sp = [0.0, 0.0, 0.0]
        self.acc_sp = [0.0, 0.0, 0.0]

    # --- entry point --------------------------------------------------------------------------------
    def wants_setpoint(self):
        """True when the next update runs the outer loops, the only ones that read the setpoint: the
        navigator need not run on the inner-loop-only cycles between (reference 7.6: guidance 50-100 Hz)."""
        return self.cycle + 1 >= self.outer_div or self.mode == "idle" or self._dirty

    def update(self, sp, est, dt):
        if self._dirty:
            self._load_params()
        if not 1e-5 < dt < 0.1:                 # also NaN: the nominal step
            dt = 0.0025
        if dt != self._dt_last:
            self._dt_last = dt
            self.dterm_gain = dt / (dt + 1.0 / (2.0 * math.pi * self.d_cutoff_hz))
        out = self.outputs
        kind = getattr(sp, "kind", None)
        if kind not in ("ground", "trajectory", "land"):
            if kind == "idle" or self.landed:
                return self._idle(out)
            sp, kind = _HOLD, "trajectory"         # no usable setpoint in flight: hold, never cut the motor
        if kind == "ground" and not self.landed:
            sp, kind = _LAND, "land"               # 'ground' while airborne: come down, do not drop
        if not est.attitude_ok and self.landed:
            kind = "ground"
        self.run_time_s += dt
        if not self.spooled and self.run_time_s >= self.runup_time:
            self.spooled = True
        self.outer_dt += dt
        self.cycle += 1
        if self.cycle >= self.outer_div or self.mode == "idle":
            self.cycle = 0
            self._outer(sp, kind, est, self.outer_dt)
            self.outer_dt = 0.0
        self._inner(est, dt)
        out[4] = self.rsc_setpoint
        return out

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
        sat = self.saturated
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
        att = self.att_des
        att[0], att[1], att[2] = roll, pitch, yaw_sp
        self.yaw_rate_ff = yaw_rate_ff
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
        att = self.att_des
        att[0], att[1], att[2] = 0.0, 0.0, est.euler[2]
        self.yaw_rate_ff = 0.0
        self.collective_cmd = self.col_land_min
        sat = self.saturated
        sat.tilt = sat.collective_high = False
        sat.collective_low = True

    # --- inner loops (every cycle) ------------------------------------------------------------------
    def _inner(self, est, dt):
        out = self.outputs
        sat = self.saturated
        # Collective slew (the servo is slower still; this keeps the tail feed-forward in step).
        col = self.collective
        step = self.col_slew * dt
        target = self.collective_cmd
        col = target if abs(target - col) <= step else (col + step if target > col else col - step)
        self.collective = col
        on_ground = self.landed or self.land_maybe
        omega = est.omega
        wp, wq, wr = omega[0], omega[1], omega[2]
        rate_override = self.rate_setpoint_override
        att = self.att_des
        shaped = self.shaped
        euler = est.euler
        if shaped is None:
            shaped = self.shaped = [euler[0], euler[1], euler[2]]
        srate = self.shaped_rate
        if rate_override is not None:
            rp = _finite(rate_override[0], 0.0)
            rq = _finite(rate_override[1], 0.0)
            rr = _finite(rate_override[2], 0.0)
            # the shaped target follows the vehicle so releasing the override is bumpless
            shaped[0], shaped[1], shaped[2] = euler[0], euler[1], euler[2]
            srate[0] = srate[1] = srate[2] = 0.0
        else:
            # ---- input shaping of the attitude target (roll, pitch, yaw) ------------------------------
            k = 1.0 / self.input_tc
            acc_r, acc_p, acc_y = self.accel_max
            rmax = self.rate_max
            # roll
            want = _sqrt_rate(att[0] - shaped[0], k, acc_r)
            lim = rmax[0]
            want = lim if want > lim else (-lim if want < -lim else want)
            if acc_r > 0.0:
                dv = acc_r * dt
                r = srate[0]
                want = r + dv if want > r + dv else (r - dv if want < r - dv else want)
            sacc_r = (want - srate[0]) / dt
            srate[0] = want
            shaped[0] += want * dt
            # pitch
            want = _sqrt_rate(att[1] - shaped[1], k, acc_p)
            lim = rmax[1]
            want = lim if want > lim else (-lim if want < -lim else want)
            if acc_p > 0.0:
                dv = acc_p * dt
                r = srate[1]
                want = r + dv if want > r + dv else (r - dv if want < r - dv else want)
            sacc_p = (want - srate[1]) / dt
            srate[1] = want
            shaped[1] += want * dt
            # yaw (wrapped), limited to the auto yaw rate plus the feed-forward
            yaw_ff = self.yaw_rate_ff
            want = _sqrt_rate(_wrap(att[2] - shaped[2]), k, acc_y) + yaw_ff
            lim = self.yaw_rate_auto + abs(yaw_ff)
            want = lim if want > lim else (-lim if want < -lim else want)
            if acc_y > 0.0:
                dv = acc_y * dt
                r = srate[2]
                want = r + dv if want > r + dv else (r - dv if want < r - dv else want)
            sacc_y = (want - srate[2]) / dt
            srate[2] = want
            shaped[2] = _wrap(shaped[2] + want * dt)
            # ---- quaternion attitude error -> body rates -----------------------------------------------
            hr, hp, hy = 0.5 * shaped[0], 0.5 * shaped[1], 0.5 * shaped[2]
            cr, sr, cp, sp_, cy, sy = _cos(hr), _sin(hr), _cos(hp), _sin(hp), _cos(hy), _sin(hy)
            tw = cr * cp * cy + sr * sp_ * sy
            tx = sr * cp * cy - cr * sp_ * sy
            ty = cr * sp_ * cy + sr * cp * sy
            tz = cr * cp * sy - sr * sp_ * cy
            qw, qx, qy, qz = est.q
            # e = conj(q) * q_target: the rotation from the body to the target, in body axes
            ew = qw * tw + qx * tx + qy * ty + qz * tz
            ex = qw * tx - qx * tw - qy * tz + qz * ty
            ey = qw * ty + qx * tz - qy * tw - qz * tx
            ez = qw * tz - qx * ty + qy * tx - qz * tw
            if ew < 0.0:
                ex, ey, ez = -ex, -ey, -ez
            kr, kpi, kyw = self.k_att
            # Euler-rate feed-forward of the shaped target, in body axes (at the target attitude).
            phi, theta = shaped[0], shaped[1]
            sphi, cphi = _sin(phi), _cos(phi)
            sth, cth = _sin(theta), _cos(theta)
            dphi, dth, dpsi = srate[0], srate[1], srate[2]
            rp = 2.0 * kr * ex + dphi - sth * dpsi
            rq = 2.0 * kpi * ey + cphi * dth + sphi * cth * dpsi
            rr = 2.0 * kyw * ez - sphi * dth + cphi * cth * dpsi
        # ---- body-rate PID + feed-forward -------------------------------------------------------------
        rmax = self.rate_max
        rp = rmax[0] if rp > rmax[0] else (-rmax[0] if rp < -rmax[0] else rp)
        rq = rmax[1] if rq > rmax[1] else (-rmax[1] if rq < -rmax[1] else rq)
        rr = rmax[2] if rr > rmax[2] else (-rmax[2] if rr < -rmax[2] else rr)
        ref, refd = self.rate_ref, self.rate_refd
        if rate_override is None:
            # The shaped attitude target is already smooth (acceleration-limited): its rate goes to
            # the rate loop directly, with the flap lag compensated by the shaped acceleration.
            c1 = self.ff_c1
            ff_p = rp + c1[0] * sacc_r
            ff_q = rq + c1[1] * sacc_p
            ff_r = rr + c1[2] * sacc_y
            ref[0], ref[1], ref[2] = rp, rq, rr            # bumpless hand-over to a rate override
            refd[0] = refd[1] = refd[2] = 0.0
        else:
            # Reference model: a rate step passes a critically damped 2nd-order filter, and the
            # feed-forward inverts the flap-body mode (p''/w^2 + 2 zeta p'/w + p = FF^-1 u): a raw
            # step through FF alone rings that lightly damped mode (zeta ~0.25), ~50 % overshoot.
            ff_p, ff_q, ff_r, rp, rq, rr = self._reference(rp, rq, rr, dt)
        rsp = self.rate_sp
        rsp[0], rsp[1], rsp[2] = rp, rq, rr
        prev = self.rate_prev
        dflt = self.rate_d
        if prev is not None:
            a = self.dterm_gain
            inv_dt = 1.0 / dt
            dflt[0] += a * ((wp - prev[0]) * inv_dt - dflt[0])
            dflt[1] += a * ((wq - prev[1]) * inv_dt - dflt[1])
            dflt[2] += a * ((wr - prev[2]) * inv_dt - dflt[2])
        self.rate_prev = (wp, wq, wr)
        integ = self.rate_int
        kroll, kpitch, kyaw = self.k_rate
        leak = 1.0 - min(self.i_leak * dt, 1.0)
        # While the shaped attitude target moves, its feed-forward does the work; integrating the
        # transient lag as well would wind the integrator up and overshoot the new attitude.
        frz = self.i_freeze_rate
        # roll -> lateral cyclic
        e = rp - wp
        kp, ki, kd, kff, ilim = kroll
        if on_ground:
            integ[0] *= leak
        elif not (sat.roll > 0 and e > 0.0 or sat.roll < 0 and e < 0.0 or -frz > srate[0] or srate[0] > frz):
            i = integ[0] + ki * e * dt
            integ[0] = ilim if i > ilim else (-ilim if i < -ilim else i)
        u_lat = kff * ff_p + kp * e + integ[0] - kd * dflt[0]
        # pitch -> longitudinal cyclic
        e = rq - wq
        kp, ki, kd, kff, ilim = kpitch
        if on_ground:
            integ[1] *= leak
        elif not (sat.pitch > 0 and e > 0.0 or sat.pitch < 0 and e < 0.0 or -frz > srate[1] or srate[1] > frz):
            i = integ[1] + ki * e * dt
            integ[1] = ilim if i > ilim else (-ilim if i < -ilim else i)
        u_lon = kff * ff_q + kp * e + integ[1] - kd * dflt[1]
        # yaw -> tail rotor, with the collective-to-yaw (torque) feed-forward
        e = rr - wr
        kp, ki, kd, kff, ilim = kyaw
        if on_ground or not self.spooled:
            integ[2] *= leak
        elif not (sat.yaw > 0 and e > 0.0 or sat.yaw < 0 and e < 0.0):
            i = integ[2] + ki * e * dt
            integ[2] = ilim if i > ilim else (-ilim if i < -ilim else i)
        dc = col - self.col_zero
        if dc < 0.0:
            dc = -dc
        u_ped = kff * ff_r + kp * e + integ[2] - kd * dflt[2] + self.yaw_trim + self.col2yaw * dc * _sqrt(dc)
        # ---- limits, saturation flags, NaN guard ------------------------------------------------------
        if -1.0 < u_lat < 1.0:
            sat.roll = 0
        elif u_lat >= 1.0:
            u_lat, sat.roll = 1.0, 1
        elif u_lat <= -1.0:
            u_lat, sat.roll = -1.0, -1
        else:
            u_lat = self._recover()
        if -1.0 < u_lon < 1.0:
            sat.pitch = 0
        elif u_lon >= 1.0:
            u_lon, sat.pitch = 1.0, 1
        elif u_lon <= -1.0:
            u_lon, sat.pitch = -1.0, -1
        else:
            u_lon = self._recover()
        if -1.0 < u_ped < 1.0:
            sat.yaw = 0
        elif u_ped >= 1.0:
            u_ped, sat.yaw = 1.0, 1
        elif u_ped <= -1.0:
            u_ped, sat.yaw = -1.0, -1
        else:
            u_ped = self._recover()
        if not -1.0 <= col <= 1.0:
            col = self.col_land_min if col != col else (1.0 if col > 0 else -1.0)
            if col != col:
                col = 0.0
            self.collective = col
        out[0] = u_lat
        out[1] = u_lon
        out[2] = u_ped
        out[3] = col

    def _reference(self, rp, rq, rr, dt):
        """Rate reference model -> (ff_p, ff_q, ff_r, ref_p, ref_q, ref_r)."""
        ref, refd = self.rate_ref, self.rate_refd
        w2, w2z = self.ref_w2, self.ref_2zw
        acc = w2 * (rp - ref[0]) - w2z * refd[0]
        refd[0] += acc * dt
        ref[0] += refd[0] * dt
        ff_p = ref[0] + self.ff_c1[0] * refd[0] + self.ff_c2[0] * acc
        acc = w2 * (rq - ref[1]) - w2z * refd[1]
        refd[1] += acc * dt
        ref[1] += refd[1] * dt
        ff_q = ref[1] + self.ff_c1[1] * refd[1] + self.ff_c2[1] * acc
        acc = w2 * (rr - ref[2]) - w2z * refd[2]
        refd[2] += acc * dt
        ref[2] += refd[2] * dt
        ff_r = ref[2] + self.ff_c1[2] * refd[2]
        return ff_p, ff_q, ff_r, ref[0], ref[1], ref[2]

    def _recover(self):
        """A NaN reached an output (a NaN estimate or parameter): clear the loop states, output 0."""
        self.rate_int = [0.0, 0.0, 0.0]
        self.rate_d = [0.0, 0.0, 0.0]
        self.rate_prev = None
        self.shaped = None
        self.shaped_rate = [0.0, 0.0, 0.0]
        self.vel_int = [0.0, 0.0]
        self.vel_err_prev = None
        self.vel_d = [0.0, 0.0]
        if not self.vz_int == self.vz_int:
            self.vz_int = 0.0
        return 0.0
