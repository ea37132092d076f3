"""Rover guidance primitives: the setpoints a skid-steer rover is given for each navigator action."""
import math

from ..setpoint import Setpoint

FOLLOW_POS_GAIN_1_S = 0.5     # follow-me: speed towards the follow point per metre off it


class RoverGuidance:
    can_fly = False

    def __init__(self, est, params, controller, clock):
        self.est = est
        self.p = params.values
        self.controller = controller
        self.held_point = None

    def level_descent(self, on: bool):
        """A UGV has nothing to level (the helicopter's descent without a position)."""

    def idle(self):
        return Setpoint("idle")

    def hold(self, point=None, yaw=None):
        """Stop, or drive to `point` and stop there. Once there, GPS noise moving the estimate by a few
        centimetres must not send a vehicle that cannot pivot on a loop back: it only drives again if
        it is pushed more than NAV_ACC_RAD away."""
        if point is None:
            return Setpoint("hold", yaw_rad=yaw)
        point = tuple(point)
        reached = self.held_point == point
        if reached and self.distance(point) <= self.p["NAV_ACC_RAD"]:
            return Setpoint("hold", yaw_rad=yaw)
        if self.arrived(point, 0.0, True) or self.distance(point) < 0.05:
            self.held_point = point
            return Setpoint("hold", yaw_rad=yaw)
        self.held_point = None
        return self.goto(point, None, self.p["MPC_XY_CRUISE"], stop=True, yaw=yaw)

    def goto(self, target, origin, speed, stop=True, next_ned=None, yaw=None):
        return Setpoint("track", target_ned=tuple(target), origin_ned=tuple(origin or self.est.pos),
                        speed_m_s=speed, stop_at_target=stop, next_ned=next_ned, yaw_rad=yaw)

    def arrived(self, target, radius, stop):
        """At a stop point: at rest within the acceptance radius (the speed loop has brought it to
        the point along the track; a lateral offset left by GPS noise must not hold it there for good)."""
        if stop:
            return self.distance(target) < max(radius, 0.3) and self.ground_speed() < 0.15
        return self.distance(target) < radius

    def follow(self, target_ned, target_vel):
        """Stay FLW_TGT_DST behind the target along its direction of travel (or its bearing): the
        target's velocity as feed-forward plus FOLLOW_POS_GAIN_1_S on the distance to the follow
        point. Never back towards a moving target: ahead of the point, it slows down and waits."""
        p = self.p
        speed = math.hypot(target_vel[0], target_vel[1])
        if speed > 0.3:
            bearing = math.atan2(target_vel[1], target_vel[0])
        else:
            bearing = math.atan2(target_ned[1] - self.est.pos[1], target_ned[0] - self.est.pos[0])
        angle = bearing + math.radians(p["FLW_TGT_FA"])
        goal = (target_ned[0] + p["FLW_TGT_DST"] * math.cos(angle),
                target_ned[1] + p["FLW_TGT_DST"] * math.sin(angle), 0.0)
        if speed < 0.3:
            if self.distance(goal) < 0.5:
                return Setpoint("hold")
            return Setpoint("track", target_ned=goal, origin_ned=tuple(self.est.pos),
                            speed_m_s=min(p["FLW_TGT_MAX_VEL"], 0.5 * self.distance(goal)), stop_at_target=True)
        vn = target_vel[0] + FOLLOW_POS_GAIN_1_S * (goal[0] - self.est.pos[0])
        ve = target_vel[1] + FOLLOW_POS_GAIN_1_S * (goal[1] - self.est.pos[1])
        if vn * target_vel[0] + ve * target_vel[1] <= 0.0:
            return Setpoint("hold")
        scale = min(1.0, p["FLW_TGT_MAX_VEL"] / max(math.hypot(vn, ve), 1e-9))
        return self.velocity((vn * scale, ve * scale, 0.0))

    def velocity(self, vel_ned, yaw=None):
        return Setpoint("velocity", velocity_ned=tuple(vel_ned), yaw_rad=yaw)

    def manual(self, sticks, mode):
        throttle, steer = sticks
        if mode == "MANUAL":
            return Setpoint("manual", manual=sticks)
        yaw = self.est.euler[2]
        speed = throttle * self.p["RO_SPEED_LIM"]
        return self.velocity((speed * math.cos(yaw + steer), speed * math.sin(yaw + steer), 0.0), yaw + steer)

    def distance(self, point):
        return math.hypot(point[0] - self.est.pos[0], point[1] - self.est.pos[1])

    def ground_speed(self):
        return math.hypot(self.est.vel[0], self.est.vel[1])

    @property
    def landed(self):
        return True
