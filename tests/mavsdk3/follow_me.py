#!/usr/bin/env python3
"""Follow-me: take off, start follow_me, and feed it a target (a person on the ground at home's altitude)
walking east at 2 m/s from a point north of the vehicle (its position only, no velocity, as a phone
sends it; the script's wall clock is the target's clock); check that the vehicle follows at the configured height
and distance and ends up where the target went."""
import asyncio
import time

from common import (ScriptFailure, Watch, distance_m, first, north_east_m, offset_position, run, say, take_off_to,
                    wait_landed_and_disarmed, wait_ready_to_fly)  # first: it quiets mavsdk 3.17's rename warning
from mavsdk.follow_me import Config, TargetLocation

FOLLOW_HEIGHT_M, FOLLOW_DISTANCE_M = 8.0, 5.0
TARGET_SPEED_M_S, WALK_S = 2.0, 8.0          # wall time: the script is the target's clock
UPDATE_HZ = 5.0
HEIGHT_TOLERANCE_M = 1.5


async def fly(drone, args):
    await wait_ready_to_fly(drone)
    home = await first(drone.telemetry.home())
    await take_off_to(drone, FOLLOW_HEIGHT_M)
    watch = Watch(drone, "position", "flight_mode", keep_track=True)
    await watch.ready()

    config = Config(FOLLOW_HEIGHT_M, FOLLOW_DISTANCE_M, 0.1, Config.FollowAltitudeMode.CONSTANT, 5.0, 180.0)
    await drone.follow_me.set_config(config)
    got = await drone.follow_me.get_config()
    say(f"follow-me config: height {got.follow_height_m:g} m, distance {got.follow_distance_m:g} m, "
        f"angle {got.follow_angle_deg:g} deg")

    start = watch.position
    origin = offset_position(start.latitude_deg, start.longitude_deg, FOLLOW_DISTANCE_M, 0.0)

    def target_at(t):
        return offset_position(*origin, 0.0, TARGET_SPEED_M_S * min(t, WALK_S))

    say("starting follow-me")
    await drone.follow_me.start()
    mark = len(watch.track)
    began = time.monotonic()
    next_say, gaps = 0.0, []
    while (t := time.monotonic() - began) < WALK_S + 3.0:         # the walk, then the target stands still
        lat, lon = target_at(t)
        p = watch.position
        if t > 0.25 * WALK_S:                                      # once it has caught on
            gaps.append(distance_m(p.latitude_deg, p.longitude_deg, lat, lon))
        await drone.follow_me.set_target_location(TargetLocation(lat, lon, home.absolute_altitude_m, 0.0, 0.0, 0.0))
        if t >= next_say:
            next_say += 2.0
            say(f"  target {TARGET_SPEED_M_S * min(t, WALK_S):4.1f} m east; vehicle "
                f"{distance_m(p.latitude_deg, p.longitude_deg, lat, lon):4.1f} m from it, "
                f"{p.relative_altitude_m:4.1f} m above home, mode {watch.flight_mode}")
        await asyncio.sleep(1.0 / UPDATE_HZ)

    end = watch.position
    gap = distance_m(end.latitude_deg, end.longitude_deg, lat, lon)
    moved = north_east_m(end.latitude_deg, end.longitude_deg, start.latitude_deg, start.longitude_deg)[1]
    heights = [p.relative_altitude_m for p in watch.track[mark:]]
    walked = TARGET_SPEED_M_S * WALK_S
    say(f"target walked {walked:g} m east; the vehicle moved {moved:.1f} m east, "
        f"kept {min(gaps):.1f}..{max(gaps):.1f} m from it and ended {gap:.1f} m from it; "
        f"height {min(heights):.1f}..{max(heights):.1f} m above home")
    await drone.follow_me.stop()
    if str(watch.flight_mode) != "HOLD" and await drone.follow_me.is_active():
        raise ScriptFailure("follow_me.stop() did not end follow-me")
    if abs(gap - FOLLOW_DISTANCE_M) > 1.5:
        raise ScriptFailure(f"the vehicle did not end {FOLLOW_DISTANCE_M:g} m from the target: it ended {gap:.1f} m "
                            f"from it (moved {moved:.1f} m east, the target {walked:g} m)")
    if not (FOLLOW_DISTANCE_M - 3.0 < min(gaps) and max(gaps) < FOLLOW_DISTANCE_M + 5.0):     # lag allowed
        raise ScriptFailure(f"the vehicle did not keep about {FOLLOW_DISTANCE_M:g} m from the walking target: "
                            f"{min(gaps):.1f}..{max(gaps):.1f} m")
    if moved < 0.5 * walked:
        raise ScriptFailure(f"the vehicle did not follow: it moved {moved:.1f} m east, the target {walked:g} m")
    if max(abs(h - FOLLOW_HEIGHT_M) for h in heights) > HEIGHT_TOLERANCE_M:
        raise ScriptFailure(f"follow height left {FOLLOW_HEIGHT_M:g} +- {HEIGHT_TOLERANCE_M:g} m: "
                            f"{min(heights):.1f}..{max(heights):.1f} m above home")
    watch.close()
    say("landing")
    await drone.action.land()
    await wait_landed_and_disarmed(drone)


if __name__ == "__main__":
    run(fly, __doc__, timeout_s=120.0)
