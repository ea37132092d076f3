#!/usr/bin/env python3
"""Arm, take off to 5 m, hover a few seconds, land where it is, and check each step in telemetry."""
import asyncio

from common import ScriptFailure, distance_m, first, run, say, take_off_to, wait_landed_and_disarmed, wait_ready_to_fly

ALTITUDE_M = 5.0


async def fly(drone, args):
    await wait_ready_to_fly(drone)
    start = await first(drone.telemetry.position())
    await take_off_to(drone, ALTITUDE_M)
    if not await first(drone.telemetry.in_air()):
        raise ScriptFailure("hovering at the takeoff altitude but telemetry says not in the air")
    await asyncio.sleep(2.0)
    hover = await first(drone.telemetry.position())
    drift = distance_m(hover.latitude_deg, hover.longitude_deg, start.latitude_deg, start.longitude_deg)
    say(f"hovering at {hover.relative_altitude_m:.2f} m, {drift:.2f} m from the takeoff spot")
    if abs(hover.relative_altitude_m - ALTITUDE_M) > 1.0 or drift > 3.0:
        raise ScriptFailure(f"hover not held: {hover.relative_altitude_m:.2f} m above home (want {ALTITUDE_M:g}), "
                            f"{drift:.2f} m from the takeoff spot")
    say("landing")
    await drone.action.land()
    await wait_landed_and_disarmed(drone)
    down = await first(drone.telemetry.position())
    say(f"landed at {down.relative_altitude_m:.2f} m above home")
    if abs(down.relative_altitude_m) > 0.7:
        raise ScriptFailure(f"'landed' at {down.relative_altitude_m:.2f} m above home")


if __name__ == "__main__":
    run(fly, __doc__, timeout_s=90.0)
