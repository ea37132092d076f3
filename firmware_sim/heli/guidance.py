"""Helicopter guidance primitives: LSPB legs, vertical takeoff, landing, orbits and helices, follow
and velocity setpoints, each a 'trajectory' (or 'land' / 'ground') Setpoint for the flight controller.

A primitive keeps its trajectory while the navigator keeps asking for the same thing; asking for
something else starts a new trajectory from where the helicopter is, so every leg starts at rest
at the current position (the paper's stop-to-stop LSPB legs).
"""
import math

from ..setpoint import Setpoint
from ..trajectory import Circle, Line


class HeliGuidance:
    can_fly = True

    def __init__(self, est, params, controller, clock):
        self.est = est
        self.p = params.values
        self.controller = controller
        self.clock = clock
        self.key = None
        self.trajectory = None
        self.started_s = 0.0
        self.yaw_hold = None
        self.leveled = False         # level_descent() holds the attitude override

    # --- helpers -----------------------------------------------------------------------------
    def _start(self, key, make):
        if key != self.key:
            self.key = key
            self.trajectory = make()
            self.started_s = self.clock.sim_s
        return self.trajectory

    def _elapsed(self):
        return self.clock.sim_s - self.started_s

    def _here(self):
        return tuple(self.est.pos)

    def _yaw(self, yaw):
        if yaw is not None and math.isfinite(yaw):
            self.yaw_hold = yaw
            return yaw
        if self.yaw_hold is None:
            self.yaw_hold = self.est.euler[2]
        return self.yaw_hold

    def _sample(self, traj, yaw):
        pos, vel, acc = traj.sample(self._elapsed())
        return Setpoint("trajectory", target_ned=pos, velocity_ned=vel, accel_ned=acc, yaw_rad=self._yaw(yaw))

    @property
    def landed(self):
        return self.controller.landed

    def distance(self, point):
        return math.hypot(point[0] - self.est.pos[0], point[1] - self.est.pos[1])

    def ground_speed(self):
        return math.hypot(self.est.vel[0], self.est.vel[1])

    # --- primitives -------------------------------------------------------------------------------
    def idle(self):
        self.key = None
        self.yaw_hold = None
        return Setpoint("idle")

    def ground(self):
        self.key = None
        self.yaw_hold = None
        return Setpoint("ground")

    def hold(self, point=None, yaw=None):
        if self.landed and self.key != "takeoff":
            return self.ground()        # holding on the ground never lifts off
        point = tuple(point) if point is not None else None
        traj = self._start(("hold", point), lambda: Line(self._here(), point or self._here(),
                                                           self.p["MPC_XY_CRUISE"], self.p["MPC_ACC_HOR"]))
        return self._sample(traj, yaw)

    def goto(self, target, origin, speed, stop=True, next_ned=None, yaw=None):
        target = tuple(target)
        traj = self._start(("goto", target, speed), lambda: Line(self._here(), target, speed, self.p["MPC_ACC_HOR"]))
        return self._sample(traj, yaw)

    def arrived(self, target, radius, stop):
        if self.trajectory is None or self._elapsed() < self.trajectory.duration:
            return False
        d3 = math.sqrt(sum((t - e) ** 2 for t, e in zip(target, self.est.pos)))
        return d3 < radius

    def takeoff(self, down_target):
        """(setpoint, done): spool up on the ground, then climb vertically to down_target."""
        if not self.controller.spooled:
            self.key = None
            return Setpoint("ground"), False
        here = self._here()
        traj = self._start(("takeoff", round(down_target, 3)),
                           lambda: Line(here, (here[0], here[1], down_target), self.p["MPC_Z_VEL_MAX_UP"],
                                        self.p["MPC_ACC_UP_MAX"]))
        done = self._elapsed() >= traj.duration and abs(self.est.pos[2] - down_target) < 0.5
        return self._sample(traj, None), done

    def level_descent(self, on: bool):
        """Fly level instead of holding a position (the horizontal loops are given a level attitude;
        the altitude loop keeps descending): for landing without a position estimate."""
        ctl = self.controller
        if on and not self.leveled:
            ctl.attitude_setpoint_override = (ctl.roll_trim, 0.0, math.nan)
        elif not on and self.leveled:
            ctl.attitude_setpoint_override = None
        self.leveled = on

    def land(self, point=None, target_vel=None):
        """(setpoint, landed): descend over point (or here) until the controller reports touchdown."""
        if self.landed and self.key == "land":
            return Setpoint("ground"), True
        self.key = "land"
        return Setpoint("land", target_ned=tuple(point) if point is not None else None,
                        descent_rate_m_s=self.p["MPC_LAND_SPEED"], yaw_rad=self._yaw(None),
                        target_velocity_ned=tuple(target_vel) if target_vel else None), False

    def orbit(self, centre, radius, speed, turns, down_end=None, yaw_to_centre=True):
        """(setpoint, done): circle `turns` times about centre; a helix if down_end differs."""
        centre = tuple(centre)

        def make():
            here = self._here()
            ang = math.atan2(here[1] - centre[1], here[0] - centre[0])
            climb = 0.0 if down_end is None else here[2] - down_end
            start = (centre[0] + radius * math.cos(ang), centre[1] + radius * math.sin(ang), here[2])
            return Circle((centre[0], centre[1], here[2]), radius, speed, turns, start, self.p["MPC_ACC_HOR"],
                          climb_m=climb)
        traj = self._start(("orbit", centre, radius, speed, turns, down_end), make)
        pos, vel, acc = traj.sample(self._elapsed())
        yaw = math.atan2(centre[1] - self.est.pos[1], centre[0] - self.est.pos[0]) if yaw_to_centre else None
        sp = Setpoint("trajectory", target_ned=pos, velocity_ned=vel, accel_ned=acc, yaw_rad=self._yaw(yaw))
        return sp, self._elapsed() >= traj.duration

    def follow(self, target_ned, target_vel):
        """Hold FLW_TGT_DST behind and FLW_TGT_HT above the target, with its velocity as feed-forward.

        Far from the goal the helicopter closes in on a velocity command (the target's velocity plus a
        capped approach speed), so a distant goal never becomes a position step; near it, a position
        setpoint with the target's velocity as feed-forward. The heading is held: a camera pointed
        down does not need it, and turning while tracking a moving deck only disturbs the track.
        """
        p = self.p
        speed = math.hypot(target_vel[0], target_vel[1])
        bearing = math.atan2(target_vel[1], target_vel[0]) if speed > 0.3 else self.est.euler[2]
        angle = bearing + math.radians(p["FLW_TGT_FA"])
        dist = p["FLW_TGT_DST"]
        goal = (target_ned[0] + dist * math.cos(angle), target_ned[1] + dist * math.sin(angle),
                target_ned[2] - p["FLW_TGT_HT"])
        self.key = "follow"
        limit = p["MPC_XY_VEL_MAX"]
        vel = [max(-limit, min(limit, v)) for v in target_vel[:2]]
        dn, de = goal[0] - self.est.pos[0], goal[1] - self.est.pos[1]
        gap = math.hypot(dn, de)
        if gap > 2.0:
            approach = min(p["MPC_XY_CRUISE"], 0.5 * gap)
            vel = [vel[0] + approach * dn / gap, vel[1] + approach * de / gap]
            climb = max(-1.0, min(1.0, 0.5 * (goal[2] - self.est.pos[2])))
            return Setpoint("trajectory", target_ned=(None, None, goal[2]), velocity_ned=(vel[0], vel[1], climb),
                            yaw_rad=self._yaw(None))
        return Setpoint("trajectory", target_ned=goal, velocity_ned=(vel[0], vel[1], 0.0), yaw_rad=self._yaw(None))

    def _heading(self, yaw, yaw_rate):
        """(yaw, yaw-rate feed-forward) of an offboard setpoint, as PX4's offboard flies them: a yaw holds
        that heading (the rate, if also given, is its feed-forward); a rate alone turns the heading at
        that rate (yaw None: the controller integrates its held heading); neither holds the heading."""
        rate = yaw_rate if yaw_rate is not None and math.isfinite(yaw_rate) else None
        if rate is not None and (yaw is None or not math.isfinite(yaw)):
            self.yaw_hold = None            # whatever holds the heading next starts from where it is then
            return None, rate
        return self._yaw(yaw), rate or 0.0

    def track_point(self, point, vel=None, yaw=None, yaw_rate=None):
        """A position (+ velocity feed-forward) setpoint as given, e.g. from offboard."""
        self.key = "offboard"
        yaw, rate = self._heading(yaw, yaw_rate)
        return Setpoint("trajectory", target_ned=tuple(point), velocity_ned=tuple(vel) if vel else None,
                        yaw_rad=yaw, yaw_rate_rad_s=rate)

    def velocity(self, vel_ned, yaw=None, yaw_rate=None):
        self.key = "velocity"
        yaw, rate = self._heading(yaw, yaw_rate)
        return Setpoint("trajectory", target_ned=None, velocity_ned=tuple(vel_ned), yaw_rad=yaw, yaw_rate_rad_s=rate)

    def attitude(self, attitude=None, body_rates=None, thrust=None):
        """Offboard attitude or body rates (+ thrust): the controller's inner loops fly them directly."""
        self.key = "attitude"
        self.yaw_hold = None
        return Setpoint("attitude", attitude_rad=attitude, body_rates_rad_s=body_rates, thrust=thrust)

    def manual(self, sticks, mode):
        throttle, steer = sticks
        return self.velocity((0.0, 0.0, -throttle * self.p["MPC_Z_VEL_MAX_UP"]), self.est.euler[2] + steer)
