#!/usr/bin/env python3
"""Take off to 8 m, do_orbit() a circle of 10 m radius about a point 10 m north at 3 m/s, and check from the
positions that the vehicle flew most of a full turn on that circle at that altitude; then hold and land."""
import asyncio
import math

from common import (ScriptFailure, Watch, distance_m, north_east_m, offset_position, run, say, take_off_to,
                    wait_landed_and_disarmed, wait_ready_to_fly)  # first: it quiets mavsdk 3.17's rename warning
from mavsdk.action import OrbitYawBehavior

ALTITUDE_M = 8.0
RADIUS_M, SPEED_M_S = 10.0, 3.0
SWEEP_DEG = 300.0                 # how much of the turn must be seen on the circle
RADIUS_TOLERANCE_M, ALT_TOLERANCE_M = 2.0, 1.5


def swept_deg(track, centre_lat, centre_lon):
    """Signed angle (degrees, unwrapped) that a list of positions sweeps about a centre."""
    total, previous = 0.0, None
    for p in track:
        north, east = north_east_m(p.latitude_deg, p.longitude_deg, centre_lat, centre_lon)
        angle = math.atan2(east, north)
        if previous is not None:
            total += (angle - previous + math.pi) % (2 * math.pi) - math.pi
        previous = angle
    return math.degrees(total)


async def fly(drone, args):
    await wait_ready_to_fly(drone)
    here = await take_off_to(drone, ALTITUDE_M)
    watch = Watch(drone, "position", "flight_mode", keep_track=True)
    await watch.ready()
    centre_lat, centre_lon = offset_position(here.latitude_deg, here.longitude_deg, RADIUS_M, 0.0)
    say(f"orbit: radius {RADIUS_M:g} m about a point {RADIUS_M:g} m north, {SPEED_M_S:g} m/s")
    await drone.action.do_orbit(RADIUS_M, SPEED_M_S, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER,
                                centre_lat, centre_lon, here.absolute_altitude_m)

    # The part of the track on the circle: from the first position within tolerance of the radius.
    def on_circle():
        track = watch.track
        for i, p in enumerate(track):
            if abs(distance_m(p.latitude_deg, p.longitude_deg, centre_lat, centre_lon) - RADIUS_M) < RADIUS_TOLERANCE_M:
                return track[i:]
        return []

    progress = {"next": 0.0}

    def done():
        swept = abs(swept_deg(on_circle(), centre_lat, centre_lon))
        if swept >= progress["next"]:
            progress["next"] = swept + 60.0
            say(f"  swept {swept:3.0f} deg, mode {watch.flight_mode}")
        return swept >= SWEEP_DEG

    def describe():
        p = watch.position
        return (f"orbit: only {abs(swept_deg(on_circle(), centre_lat, centre_lon)):.0f} deg swept about the centre; "
                f"now {distance_m(p.latitude_deg, p.longitude_deg, centre_lat, centre_lon):.1f} m from it, "
                f"{p.relative_altitude_m:.1f} m above home, mode {watch.flight_mode}")

    await watch.until(done, 90.0, describe, interval_s=0.2)
    circle = on_circle()
    radii = [distance_m(p.latitude_deg, p.longitude_deg, centre_lat, centre_lon) for p in circle]
    alts = [p.relative_altitude_m for p in circle]
    say(f"on the circle: radius {min(radii):.2f}..{max(radii):.2f} m, altitude {min(alts):.2f}..{max(alts):.2f} m")
    if max(abs(r - RADIUS_M) for r in radii) > RADIUS_TOLERANCE_M:
        raise ScriptFailure(f"the orbit left the circle: radius {min(radii):.2f}..{max(radii):.2f} m "
                            f"(want {RADIUS_M:g} +- {RADIUS_TOLERANCE_M:g})")
    if max(abs(a - ALTITUDE_M) for a in alts) > ALT_TOLERANCE_M:
        raise ScriptFailure(f"the orbit's altitude was {min(alts):.2f}..{max(alts):.2f} m (want {ALTITUDE_M:g})")
    watch.close()
    say("hold, then land")
    await drone.action.hold()
    await asyncio.sleep(1.0)
    await drone.action.land()
    await wait_landed_and_disarmed(drone)


if __name__ == "__main__":
    run(fly, __doc__, timeout_s=150.0)
