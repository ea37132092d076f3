#!/usr/bin/env python3
"""Offboard velocity in the body frame (set_velocity_body): take off, start offboard, fly forward, then to
the right, climb, turn 90 degrees with a yaw rate and fly forward again, which must now be along the new
heading; every step is checked against the velocities and positions in telemetry. Then stop offboard
(hold) and land."""
import asyncio
import math

from common import (ScriptFailure, Watch, distance_m, north_east_m, run, say, take_off_to, wait_landed_and_disarmed,
                    wait_ready_to_fly)  # first: it quiets mavsdk 3.17's rename warning
from mavsdk.offboard import OffboardError, VelocityBodyYawspeed

ALTITUDE_M = 8.0
SPEED_M_S = 2.0
SPEED_TOLERANCE_M_S = 0.5
SETTLE_S = 20.0                   # wall seconds for a velocity step to settle (a paced stack: 1x)
FLY_S = 1.0                       # wall seconds flown at the settled velocity before the next step


def wrap_deg(angle):
    return (angle + 180.0) % 360.0 - 180.0


class Vehicle:
    def __init__(self, watch):
        self.w = watch

    def yaw_deg(self):
        return self.w.attitude_euler.yaw_deg

    def body_velocity(self):
        """(forward, right, down) m/s from the NED velocity and the heading."""
        v, yaw = self.w.velocity_ned, math.radians(self.yaw_deg())
        forward = v.north_m_s * math.cos(yaw) + v.east_m_s * math.sin(yaw)
        right = -v.north_m_s * math.sin(yaw) + v.east_m_s * math.cos(yaw)
        return forward, right, v.down_m_s

    def describe(self):
        f, r, d = self.body_velocity()
        return (f"body velocity forward {f:+.2f} right {r:+.2f} down {d:+.2f} m/s, heading {self.yaw_deg():.0f} deg, "
                f"{self.w.position.relative_altitude_m:.1f} m above home, mode {self.w.flight_mode}")


async def step(drone, vehicle, name, forward, right, down, yawspeed=0.0):
    """Command a body velocity, wait until telemetry shows it, fly it for FLY_S; returns the track's bearing and
    length over those FLY_S seconds (None for a yaw-only step)."""
    say(f"{name}: forward {forward:+g}, right {right:+g}, down {down:+g} m/s, yaw rate {yawspeed:+g} deg/s")
    await drone.offboard.set_velocity_body(VelocityBodyYawspeed(forward, right, down, yawspeed))
    want = (forward, right, down)

    def settled():
        return all(abs(g - w) < SPEED_TOLERANCE_M_S for g, w in zip(vehicle.body_velocity(), want))
    await vehicle.w.until(settled, SETTLE_S, lambda: f"{name}: set_velocity_body({forward:g}, {right:g}, {down:g}) "
                          f"not flown: {vehicle.describe()}")
    say(f"  settled: {vehicle.describe()}")
    a = vehicle.w.position
    await asyncio.sleep(FLY_S)
    b = vehicle.w.position
    if not settled():
        raise ScriptFailure(f"{name}: the velocity did not hold: {vehicle.describe()}")
    north, east = north_east_m(b.latitude_deg, b.longitude_deg, a.latitude_deg, a.longitude_deg)
    return math.degrees(math.atan2(east, north)), math.hypot(north, east), b.relative_altitude_m - a.relative_altitude_m


def check_bearing(name, bearing_length, want_deg):
    bearing, length, _ = bearing_length
    off = wrap_deg(bearing - want_deg)
    say(f"  {name}: moved {length:.1f} m towards {bearing:.0f} deg (want {want_deg:.0f} deg, off by {off:+.0f})")
    if length < 0.5 or abs(off) > 25.0:
        raise ScriptFailure(f"{name}: moved {length:.1f} m towards {bearing:.0f} deg, want towards {want_deg:.0f} deg")


async def fly(drone, args):
    await wait_ready_to_fly(drone)
    await take_off_to(drone, ALTITUDE_M)
    watch = Watch(drone, "position", "velocity_ned", "attitude_euler", "flight_mode")
    await watch.ready()
    vehicle = Vehicle(watch)

    await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
    say("starting offboard")
    try:
        await drone.offboard.start()
    except OffboardError as exc:
        raise ScriptFailure(f"offboard.start() refused: {exc._result.result} ({exc._result.result_str}) "
                            f"after a set_velocity_body setpoint; {vehicle.describe()}") from None
    await watch.until(lambda: str(watch.flight_mode) == "OFFBOARD", 5.0,
                      lambda: f"offboard.start() returned but the mode is {watch.flight_mode}")
    heading = vehicle.yaw_deg()
    say(f"in OFFBOARD, heading {heading:.0f} deg")

    check_bearing("forward", await step(drone, vehicle, "forward", SPEED_M_S, 0.0, 0.0), heading)
    check_bearing("right", await step(drone, vehicle, "right", 0.0, SPEED_M_S, 0.0), heading + 90.0)
    _, _, climbed = await step(drone, vehicle, "climb", 0.0, 0.0, -1.0)
    say(f"  climb: {climbed:+.2f} m in {FLY_S:g} s")
    if climbed < 0.5:
        raise ScriptFailure(f"climb at 1 m/s (down -1) rose only {climbed:+.2f} m")

    # Turn right by 90 degrees with a yaw rate, then forward must follow the new heading.
    say("turning 90 deg right at 30 deg/s")
    await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0))
    await watch.until(lambda: wrap_deg(vehicle.yaw_deg() - heading) > 80.0, SETTLE_S,
                      lambda: f"yaw rate 30 deg/s: heading {vehicle.yaw_deg():.0f} deg, "
                              f"{wrap_deg(vehicle.yaw_deg() - heading):+.0f} deg from the start ({vehicle.describe()})")
    await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
    await asyncio.sleep(0.5)
    turned = vehicle.yaw_deg()
    say(f"  heading now {turned:.0f} deg ({wrap_deg(turned - heading):+.0f} deg)")
    check_bearing("forward after the turn", await step(drone, vehicle, "forward after the turn", SPEED_M_S, 0.0, 0.0),
                  turned)

    await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
    say("stopping offboard")
    await drone.offboard.stop()
    await watch.until(lambda: str(watch.flight_mode) != "OFFBOARD", 5.0,
                      lambda: f"still {watch.flight_mode} after offboard.stop()")
    here = watch.position
    await asyncio.sleep(1.0)
    there = watch.position
    moved = distance_m(here.latitude_deg, here.longitude_deg, there.latitude_deg, there.longitude_deg)
    say(f"mode {watch.flight_mode}, {moved:.1f} m moved in the last second; landing")
    watch.close()
    await drone.action.land()
    await wait_landed_and_disarmed(drone)


if __name__ == "__main__":
    run(fly, __doc__, timeout_s=120.0)
