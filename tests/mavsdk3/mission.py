#!/usr/bin/env python3
"""Upload a four-waypoint mission, arm, start it from the ground, follow its progress to the end, and check
from the positions that every waypoint was reached; then land."""
import asyncio

from common import (ScriptFailure, Watch, distance_m, first, offset_position, run, say, wait_landed_and_disarmed,
                    wait_ready_to_fly)  # first: it quiets mavsdk 3.17's rename warning
from mavsdk.mission import MissionItem, MissionPlan

# (north m, east m, altitude above home m) from home, flown at SPEED_M_S.
WAYPOINTS = [(15.0, 0.0, 10.0), (15.0, 15.0, 10.0), (0.0, 15.0, 8.0), (0.0, 5.0, 8.0)]
SPEED_M_S = 4.0
REACHED_M = 2.5                  # how close the track must pass to each waypoint


def waypoint(lat, lon, alt):
    return MissionItem(lat, lon, alt, SPEED_M_S, False, float("nan"), float("nan"), MissionItem.CameraAction.NONE,
                       float("nan"), float("nan"), 1.0, float("nan"), float("nan"), MissionItem.VehicleAction.NONE)


async def fly(drone, args):
    await wait_ready_to_fly(drone)
    home = await first(drone.telemetry.home())
    points = [(*offset_position(home.latitude_deg, home.longitude_deg, n, e), alt) for n, e, alt in WAYPOINTS]
    plan = MissionPlan([waypoint(*p) for p in points])
    await drone.mission.set_return_to_launch_after_mission(False)
    say(f"uploading {len(points)} waypoints")
    await drone.mission.upload_mission(plan)
    watch = Watch(drone, "position", "flight_mode", keep_track=True)
    await watch.ready()
    say("arming and starting the mission")
    await drone.action.arm()
    await drone.mission.start_mission()

    async def follow_progress():
        async for progress in drone.mission.mission_progress():
            say(f"  mission progress {progress.current}/{progress.total}, mode {watch.flight_mode}, "
                f"{watch.position.relative_altitude_m:.1f} m above home")
            if progress.total and progress.current == progress.total:
                return
    try:
        await asyncio.wait_for(follow_progress(), 120.0)
    except asyncio.TimeoutError:
        raise ScriptFailure(f"the mission did not reach its end in 120 s (mode {watch.flight_mode})") from None
    if not await drone.mission.is_mission_finished():
        raise ScriptFailure("mission progress reached the end but is_mission_finished() is false")
    say("mission finished")

    for i, (lat, lon, alt) in enumerate(points):
        closest = min(watch.track, key=lambda p: distance_m(p.latitude_deg, p.longitude_deg, lat, lon))
        d = distance_m(closest.latitude_deg, closest.longitude_deg, lat, lon)
        say(f"waypoint {i}: passed {d:.2f} m from it at {closest.relative_altitude_m:.2f} m (want {alt:g})")
        if d > REACHED_M or abs(closest.relative_altitude_m - alt) > 1.5:
            raise ScriptFailure(f"waypoint {i} was not reached: closest pass {d:.2f} m at "
                                f"{closest.relative_altitude_m:.2f} m above home (want {alt:g} m)")
    watch.close()
    say("landing")
    await drone.action.land()
    await wait_landed_and_disarmed(drone)


if __name__ == "__main__":
    run(fly, __doc__, timeout_s=180.0)
