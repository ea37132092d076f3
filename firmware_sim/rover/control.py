"""Skid-steer rover control: line-of-sight (pure-pursuit) guidance on straight tracks, a speed loop
and a heading -> yaw-rate loop, and a mixer from force and moment to the four thrusters.

The loops work in forces, with the identified vehicle model (UGV_* params) as feed-forward: this
plant balances Coulomb drag at u ~ 0.42 for any speed, so a cruise-throttle feed-forward is wrong
for it (reference vehicle-dynamics.md 6.4); u_ff = F^-1(mu m g/4 + m a/4) is right.
"""
import math

from ..control.pid import Pid
from ..frames import wrap_pi
from ..setpoint import Setpoint

GRAVITY = 9.80665
STOP_SPEED_M_S = 0.05


class RoverController:
    def __init__(self, params):
        self.p = params.values      # the live dict: plain lookups on the hot path
        self.speed_pid = Pid(0.0)
        self.yaw_rate_pid = Pid(0.0)
        self.speed_ramp = 0.0          # slew-limited speed setpoint
        self.yaw_rate_ramp = 0.0
        self.hold_yaw = None
        self.final_heading = None
        self.cross_track_m = 0.0
        self.along_track_m = 0.0
        self.outputs = [0.0] * 16

    def reset(self):
        self.speed_pid.reset()
        self.yaw_rate_pid.reset()
        self.speed_ramp = 0.0
        self.yaw_rate_ramp = 0.0
        self.hold_yaw = None
        self.final_heading = None

    # --- guidance -------------------------------------------------------------------------------
    def _track(self, sp: Setpoint, pos, speed):
        """Desired heading and speed to follow origin -> target (pure pursuit on the line).

        Close to a stop target the heading is frozen along the track and only the along-track
        distance drives the speed: re-aiming at a point half a metre away (or just passed) would
        make a vehicle that cannot pivot on the spot circle around it.
        """
        p = self.p
        tn, te = sp.target_ned[0], sp.target_ned[1]
        origin = sp.origin_ned or pos
        on, oe = origin[0], origin[1]
        dn, de = tn - on, te - oe
        length = math.hypot(dn, de)
        to_go = math.hypot(tn - pos[0], te - pos[1])
        if length < 0.5:
            # No usable track (a target right next to the start): aim at the target itself.
            heading = math.atan2(te - pos[1], tn - pos[0])
            self.cross_track_m = 0.0
            along_to_go = to_go
        else:
            un, ue = dn / length, de / length
            rn, re = pos[0] - on, pos[1] - oe
            self.along_track_m = rn * un + re * ue
            self.cross_track_m = -rn * ue + re * un          # + = right of the track
            along_to_go = length - self.along_track_m
            lookahead = min(max(p["PP_LOOKAHD_GAIN"] * abs(speed), p["PP_LOOKAHD_MIN"]), p["PP_LOOKAHD_MAX"])
            heading = math.atan2(ue, un) - math.atan2(self.cross_track_m, lookahead)
        speed_sp = min(sp.speed_m_s, p["RO_SPEED_LIM"])
        if not sp.stop_at_target and sp.next_ned is not None and length >= 0.5:
            speed_sp = min(speed_sp, self._corner_speed(sp, dn / length, de / length, along_to_go, speed_sp))
        if sp.stop_at_target:
            if to_go < 1.0 and self.final_heading is not None:
                heading = self.final_heading
            elif to_go < 1.0:
                self.final_heading = heading
            # Arrive at rest: v^2 = 2 a d with a margin, and a floor so the last centimetres close.
            speed_sp = min(speed_sp, math.sqrt(2 * 0.8 * p["RO_DECEL_LIM"] * max(along_to_go, 0.0)) + 0.05)
            if along_to_go < 0.03:
                speed_sp = 0.0
        if to_go >= 1.0:
            self.final_heading = None
        return heading, speed_sp

    def _corner_speed(self, sp, un, ue, along_to_go, cruise):
        """Slow down ahead of a pass-through corner: the sharper the turn, the slower, so that the
        turn radius v / yaw_rate_max stays well inside the acceptance radius."""
        nn, ne = sp.next_ned[0] - sp.target_ned[0], sp.next_ned[1] - sp.target_ned[1]
        next_len = math.hypot(nn, ne)
        if next_len < 0.1:
            return cruise
        turn = math.acos(max(-1.0, min(1.0, (un * nn + ue * ne) / next_len)))
        corner = max(0.4, cruise * math.cos(turn / 2) ** 2)
        return math.sqrt(corner * corner + 2 * 0.8 * self.p["RO_DECEL_LIM"] * max(along_to_go, 0.0))

    # --- loops ----------------------------------------------------------------------------------
    def wants_setpoint(self):
        return True           # every loop runs every cycle (50 Hz)

    def update(self, sp: Setpoint, est, dt):
        p = self.p
        yaw = est.euler[2]
        speed = est.vel[0] * math.cos(yaw) + est.vel[1] * math.sin(yaw)
        yaw_rate = est.omega[2]
        if sp.kind == "idle":
            self.reset()
            return self._off()
        if sp.kind == "manual":
            throttle, steer = sp.manual
            return self._mix_throttle(throttle, steer)
        heading_sp, speed_sp = None, 0.0
        if sp.kind == "track" and sp.target_ned is not None:
            heading_sp, speed_sp = self._track(sp, est.pos, speed)
        elif sp.kind == "velocity" and sp.velocity_ned is not None:
            vn, ve = sp.velocity_ned[0], sp.velocity_ned[1]
            speed_sp = min(math.hypot(vn, ve), p["RO_SPEED_LIM"])
            heading_sp = math.atan2(ve, vn) if speed_sp > 0.05 else None
        elif sp.kind == "hold" and sp.yaw_rad is not None and p["UGV_REVERSIBLE"]:
            heading_sp = sp.yaw_rad        # only a reversible vehicle can turn on the spot
        if heading_sp is None:
            if self.hold_yaw is None:
                self.hold_yaw = yaw
            heading_sp = self.hold_yaw
        else:
            self.hold_yaw = heading_sp
        heading_err = wrap_pi(heading_sp - yaw)
        if speed_sp <= 0.0 and (abs(heading_err) < math.radians(5) or not p["UGV_REVERSIBLE"]):
            # Stopping: no thrust at all; Coulomb friction brakes at ~5 m/s^2 and then holds.
            self.reset()
            self.hold_yaw = heading_sp
            return self._off()
        # Turn first, drive later: a skid-steer vehicle turns on a tight arc at walking speed.
        if abs(heading_err) > math.radians(p["RD_TRANS_DRV_TRN"]):
            speed_sp = min(speed_sp, 0.4)
        else:
            speed_sp *= max(0.25, math.cos(heading_err))
        force = self._speed_loop(speed_sp, speed, dt)
        moment = self._yaw_loop(heading_err, yaw_rate, dt)
        return self._mix(force, moment, speed)

    def _speed_loop(self, speed_sp, speed, dt):
        p = self.p
        step_up, step_down = p["RO_ACCEL_LIM"] * dt, p["RO_DECEL_LIM"] * dt
        self.speed_ramp = min(speed_sp, self.speed_ramp + step_up) if speed_sp > self.speed_ramp \
            else max(speed_sp, self.speed_ramp - step_down)
        accel_ff = 0.0
        if speed_sp > self.speed_ramp + 1e-6:
            accel_ff = p["RO_ACCEL_LIM"]
        elif speed_sp < self.speed_ramp - 1e-6:
            accel_ff = -p["RO_DECEL_LIM"]
        pid = self.speed_pid
        pid.kp, pid.ki, pid.i_max = p["RO_SPEED_P"], p["RO_SPEED_I"], 2.0
        # While the ramp moves, its feed-forward does the work; integrating the ramp's lag as well
        # would only overshoot when the ramp stops.
        accel = pid.update(self.speed_ramp - speed, dt, feed_forward=accel_ff, freeze_integrator=accel_ff != 0.0)
        friction = p["UGV_DRAG_MU"] * p["UGV_MASS"] * GRAVITY if (self.speed_ramp > 0.01 or speed > 0.01) else 0.0
        return p["UGV_MASS"] * accel + friction

    def _yaw_loop(self, heading_err, yaw_rate, dt):
        p = self.p
        rate_lim = math.radians(p["RO_YAW_RATE_LIM"])
        acc_lim = math.radians(p["RO_YAW_ACCEL_LIM"])
        # Rate that can still stop at the target heading: sqrt(2 a |err|) (no overshoot).
        rate_sp = p["RO_YAW_P"] * heading_err
        rate_sp = max(-rate_lim, min(rate_lim, rate_sp))
        stop_rate = math.sqrt(2 * acc_lim * abs(heading_err))
        rate_sp = max(-stop_rate, min(stop_rate, rate_sp))
        step = acc_lim * dt
        self.yaw_rate_ramp = max(self.yaw_rate_ramp - step, min(self.yaw_rate_ramp + step, rate_sp))
        pid = self.yaw_rate_pid
        pid.kp, pid.ki, pid.i_max = p["RO_YAW_RATE_P"], p["RO_YAW_RATE_I"], 10.0
        yaw_accel = pid.update(self.yaw_rate_ramp - yaw_rate, dt)
        resist = p["UGV_DRAG_MU"] * p["UGV_MASS"] * GRAVITY * p["UGV_WHEELBASE"] / 2
        return p["UGV_YAW_INERTIA"] * yaw_accel + resist * math.tanh(self.yaw_rate_ramp / 0.05)

    # --- mixing -------------------------------------------------------------------------------
    def _thrust_to_u(self, force_n, side_speed):
        p = self.p
        reversible = bool(p["UGV_REVERSIBLE"])
        sign = 1.0 if force_n >= 0 else -1.0
        if sign < 0 and not reversible:
            return 0.0
        full = 4 * (p["UGV_THR_A"] + p["UGV_THR_B"] + p["UGV_THR_C"])
        friction = p["UGV_DRAG_MU"] * p["UGV_MASS"] * GRAVITY
        v_noload = p["UGV_TOP_SPEED"] / max(1.0 - friction / full, 0.05)
        rolloff = max(0.2, 1.0 - abs(side_speed) / v_noload)
        f = abs(force_n) / rolloff
        a, b, c = p["UGV_THR_A"], p["UGV_THR_B"], p["UGV_THR_C"]
        if f <= 0.5 * c:
            return 0.0
        u = (-b + math.sqrt(b * b + 4 * a * max(f - c, 0.0))) / (2 * a) if a > 0 else (f - c) / b
        return sign * min(max(u, 0.021), 1.0)

    def _mix(self, force, moment, speed):
        half_track = self.p["RD_WHEEL_TRACK"] / 2
        left = force / 2 + moment / (2 * half_track)
        right = force / 2 - moment / (2 * half_track)
        u_left = self._thrust_to_u(left / 2, speed)
        u_right = self._thrust_to_u(right / 2, speed)
        out = self.outputs
        out[0] = out[1] = u_left
        out[2] = out[3] = u_right
        return out

    def _mix_throttle(self, throttle, steer):
        lo = -1.0 if self.p["UGV_REVERSIBLE"] else 0.0
        out = self.outputs
        out[0] = out[1] = max(lo, min(1.0, throttle + steer))
        out[2] = out[3] = max(lo, min(1.0, throttle - steer))
        return out

    def _off(self):
        out = self.outputs
        for i in range(4):
            out[i] = 0.0
        return out
