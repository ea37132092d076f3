#!/usr/bin/env python3
"""Take off and, without waiting for the climb to end, goto_location() a point 20 m east and 5 m above the
takeoff altitude; check that the vehicle gets there, holds it, and lands there."""
import asyncio
import math

from common import (ScriptFailure, Watch, distance_m, first, offset_position, run, say, wait_landed_and_disarmed,
                    wait_ready_to_fly)

TAKEOFF_ALT_M = 5.0
EAST_M, ABOVE_TAKEOFF_M = 20.0, 5.0
TOLERANCE_M, ALT_TOLERANCE_M = 2.0, 1.0


async def fly(drone, args):
    await wait_ready_to_fly(drone)
    home = await first(drone.telemetry.home())
    goal_lat, goal_lon = offset_position(home.latitude_deg, home.longitude_deg, 0.0, EAST_M)
    goal_amsl = home.absolute_altitude_m + TAKEOFF_ALT_M + ABOVE_TAKEOFF_M
    watch = Watch(drone, "position", "flight_mode")
    await watch.ready()

    await drone.action.set_takeoff_altitude(TAKEOFF_ALT_M)
    say("arming")
    await drone.action.arm()
    say(f"taking off to {TAKEOFF_ALT_M:g} m and at once going to {EAST_M:g} m east, {goal_amsl:.1f} m AMSL")
    await drone.action.takeoff()
    await drone.action.goto_location(goal_lat, goal_lon, goal_amsl, math.nan)
    say(f"goto_location accepted at {watch.position.relative_altitude_m:.2f} m above home "
        f"(mode {watch.flight_mode})")

    def off():
        p = watch.position
        return distance_m(p.latitude_deg, p.longitude_deg, goal_lat, goal_lon), p.absolute_altitude_m - goal_amsl

    last_print = [0.0]

    def arrived():
        h, v = off()
        if asyncio.get_event_loop().time() - last_print[0] > 1.0:
            last_print[0] = asyncio.get_event_loop().time()
            say(f"  {h:5.1f} m from the goal, {v:+5.2f} m in altitude, mode {watch.flight_mode}")
        return h < TOLERANCE_M and abs(v) < ALT_TOLERANCE_M

    await watch.until(lambda: watch.position.relative_altitude_m > 1.0, 20.0,
                      lambda: f"the vehicle did not take off after takeoff() + goto_location(): "
                              f"{watch.position.relative_altitude_m:.2f} m above home, mode {watch.flight_mode}")
    say(f"climbing (mode {watch.flight_mode})")
    await watch.until(arrived, 60.0, lambda: "the vehicle did not reach the goto_location target: {:.1f} m from it, "
                      "{:+.2f} m in altitude, mode {}, {:.2f} m above home".format(
                          *off(), watch.flight_mode, watch.position.relative_altitude_m))
    say("arrived; checking that it holds there")
    await asyncio.sleep(2.0)
    h, v = off()
    say(f"after 2 s: {h:.2f} m from the goal, {v:+.2f} m in altitude")
    if h > TOLERANCE_M or abs(v) > ALT_TOLERANCE_M:
        raise ScriptFailure(f"did not hold the goto target: {h:.2f} m from it, {v:+.2f} m in altitude")
    say("landing")
    await drone.action.land()
    await wait_landed_and_disarmed(drone)
    h, _ = off()
    say(f"landed {h:.2f} m from the goto target")
    if h > TOLERANCE_M + 1.0:
        raise ScriptFailure(f"landed {h:.2f} m from the goto target")
    watch.close()


if __name__ == "__main__":
    run(fly, __doc__, timeout_s=120.0)
