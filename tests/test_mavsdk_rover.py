"""The real MAVSDK 4.x (the native ctypes binding, its synchronous API) against the rover stack.

MAVSDK listens on `stack.mavsdk_url()` (udpin); the autopilot speaks first, to that port (reference
mavlink-clients.md section 3.1). A pymavlink recorder on the GCS link logs what the same vehicle streams
there, with its simulated timestamps, so that what MAVSDK reports can be cross-checked on the wire
(e.g. that the rover really stood still at the waypoint with a hold time).
"""
import math
import time

import pytest
from mavsdk import Autopilot, Vehicle
from mavsdk.plugins.action import Action
from mavsdk.plugins.info import Info, InfoError
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.mission_raw import MissionRaw
from mavsdk.plugins.param import Param, ParamError, ParamResult
from mavsdk.plugins.telemetry import FlightMode, Telemetry
from pymavlink import mavutil

from geodesy import distance_m
from tests.mavsdk_driver import (WireRecorder, dist_to, health_text, mavsdk_system, wait_healthy_and_armable,
                                  wait_mode, wait_until)

M = mavutil.mavlink
HOME = (39.6766, -104.9619, 1640.0)      # the world origin; the rover spawns there
EARTH_R = 6378137.0

# (north m, east m, hold s): one waypoint with a stop, the rest fly-through; all within 20 m of home.
WAYPOINTS = [(15.0, 0.0, 0.0), (15.0, 15.0, 4.0), (0.0, 20.0, 0.0), (-10.0, 10.0, 0.0)]
STOP_INDEX = 1


def offset_deg(north_m, east_m):
    lat = HOME[0] + math.degrees(north_m / EARTH_R)
    lon = HOME[1] + math.degrees(east_m / (EARTH_R * math.cos(math.radians(HOME[0]))))
    return lat, lon


WAYPOINTS_DEG = [offset_deg(n, e) for n, e, _ in WAYPOINTS]


# --- identity, health, info, parameters ------------------------------------------------------------------------

@pytest.mark.timeout(120)
def test_identity_health_info_and_params(rover_stack):
    with mavsdk_system(rover_stack) as system:
        assert system.has_autopilot(), "MAVSDK found no autopilot component (compid 1)"
        assert system.get_system_id() == rover_stack.sysid(), \
            f"system id {system.get_system_id()}, expected {rover_stack.sysid()}"
        assert system.autopilot_type() == Autopilot.PX4, f"autopilot type {system.autopilot_type().name}, expected PX4"
        assert system.vehicle_type() == Vehicle.ROVER, f"vehicle type {system.vehicle_type().name}, expected ROVER"

        telemetry, info, param = Telemetry(system), Info(system), Param(system)
        wait_healthy_and_armable(telemetry)

        # Info: answered from AUTOPILOT_VERSION, which MAVSDK requests on connect.
        version = {}

        def got_version():
            try:
                version["v"] = info.get_version()
                return True
            except InfoError as exc:
                version["error"] = exc
                return False
        wait_until(got_version, 10.0, lambda: f"info.get_version() keeps failing: {version.get('error')}")
        v = version["v"]
        sw = (v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch)
        assert sw >= (1, 4, 1), f"flight software version {sw}: QGC's PX4 plugin needs >= 1.4.1 (reference 3.3)"
        ident = info.get_identification()
        assert ident.legacy_uid != 0, f"AUTOPILOT_VERSION.uid is 0: {ident}"

        # Float parameter round trip (byte-wise PX4 encoding, REAL32 echo).
        original = param.get_param_float("MPC_XY_CRUISE")
        assert original == pytest.approx(2.0), f"MPC_XY_CRUISE is {original}, the rover default is 2.0 m/s"
        param.set_param_float("MPC_XY_CRUISE", 2.5)
        assert param.get_param_float("MPC_XY_CRUISE") == pytest.approx(2.5, abs=1e-6), "MPC_XY_CRUISE set did not stick"
        with pytest.raises(ParamError) as caught:
            param.get_param_int("MPC_XY_CRUISE")
        assert caught.value.result == ParamResult.WRONG_TYPE, \
            f"get_param_int of a REAL32 param gave {caught.value.result.name}, expected WRONG_TYPE"
        param.set_param_float("MPC_XY_CRUISE", original)
        assert param.get_param_float("MPC_XY_CRUISE") == pytest.approx(original), "MPC_XY_CRUISE restore failed"
        assert param.get_param_int("SYS_AUTOSTART") != 0, "SYS_AUTOSTART must be non-zero (reference 1.3)"

        # An unknown name: the vehicle answers PARAM_ERROR, so MAVSDK fails at once instead of retrying ~3 s.
        started = time.monotonic()
        with pytest.raises(ParamError) as caught:
            param.get_param_float("NO_SUCH_PARAM")
        elapsed = time.monotonic() - started
        assert caught.value.result == ParamResult.DOES_NOT_EXIST, \
            f"unknown param gave {caught.value.result.name}, expected DOES_NOT_EXIST (PARAM_ERROR)"
        assert elapsed < 2.0, f"unknown param took {elapsed:.2f} s to fail: no PARAM_ERROR, MAVSDK timed out"


# --- mission with a stop, RTL, hold ---------------------------------------------------------------------------

def longest_stop_s(samples, lat, lon, radius_m=1.5, max_speed_m_s=0.3):
    """Longest stretch of simulated time the rover stood still within radius_m of (lat, lon)."""
    best, start = 0.0, None
    for m in samples:
        near = distance_m(m.lat * 1e-7, m.lon * 1e-7, lat, lon) < radius_m
        still = math.hypot(m.vx, m.vy) / 100.0 < max_speed_m_s
        if near and still:
            start = m.time_boot_ms if start is None else start
            best = max(best, (m.time_boot_ms - start) / 1000.0)
        else:
            start = None
    return best


def mission_plan():
    items = []
    for (lat, lon), (_, _, hold_s) in zip(WAYPOINTS_DEG, WAYPOINTS):
        items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=0.0,
                                 is_fly_through=hold_s == 0, loiter_time_s=hold_s if hold_s > 0 else None,
                                 acceptance_radius_m=1.0))
    return MissionPlan(items)


@pytest.mark.timeout(180)
def test_mission_with_stop_then_rtl_and_hold(rover_stack):
    wire = WireRecorder(rover_stack.gcs_url())
    wire.start()
    try:
        with mavsdk_system(rover_stack) as system:
            telemetry, action = Telemetry(system), Action(system)
            mission, mission_raw = Mission(system), MissionRaw(system)
            wait_healthy_and_armable(telemetry)

            # Upload, then download through both plugins and compare with what we sent.
            mission.upload_mission(mission_plan())
            down = mission.download_mission().mission_items
            assert len(down) == len(WAYPOINTS), f"downloaded {len(down)} mission items, uploaded {len(WAYPOINTS)}"
            for i, (item, (lat, lon), (_, _, hold_s)) in enumerate(zip(down, WAYPOINTS_DEG, WAYPOINTS)):
                assert item.latitude_deg == pytest.approx(lat, abs=2e-7) and \
                    item.longitude_deg == pytest.approx(lon, abs=2e-7), \
                    f"item {i} came back at {item.latitude_deg}, {item.longitude_deg}; uploaded {lat}, {lon}"
                assert item.relative_altitude_m == pytest.approx(0.0, abs=0.01), f"item {i}: {item}"
                assert item.acceptance_radius_m == pytest.approx(1.0), f"item {i} acceptance radius: {item}"
                if hold_s > 0:
                    assert item.loiter_time_s == pytest.approx(hold_s), f"item {i} lost its hold time: {item}"
                    assert not item.is_fly_through, f"item {i} with a stop came back fly-through: {item}"
            raw = mission_raw.download_mission()
            raw_wps = [it for it in raw if it.command == M.MAV_CMD_NAV_WAYPOINT]
            assert [(it.x, it.y) for it in raw_wps] == \
                [(round(lat * 1e7), round(lon * 1e7)) for lat, lon in WAYPOINTS_DEG], \
                f"mission_raw waypoints differ from the upload: {[str(it) for it in raw]}"
            assert [it.seq for it in raw] == list(range(len(raw))), f"raw seqs not 0..n-1: {[it.seq for it in raw]}"
            assert sum(it.current for it in raw) == 1, f"not exactly one current item: {[str(it) for it in raw]}"

            # Arm and fly it.
            assert telemetry.health().is_armable, f"not armable before arming: {health_text(telemetry)}"
            action.arm()
            wait_until(telemetry.armed, 3.0, lambda: f"telemetry.armed() stays false after arm(); {wire.summary()}")
            home = telemetry.home()
            assert distance_m(home.latitude_deg, home.longitude_deg, HOME[0], HOME[1]) < 3.0, \
                f"home {home.latitude_deg}, {home.longitude_deg} is not where the rover spawned ({HOME})"

            mission.start_mission()
            wait_mode(telemetry, FlightMode.MISSION, wire=wire)
            took = wait_until(mission.is_mission_finished, 60.0,
                              lambda: f"is_mission_finished() still false; progress {mission.mission_progress()}, "
                                      f"position {telemetry.position()}; {wire.summary()}", interval=0.2)
            print(f"mission finished after {took:.1f} s wall")
            last_lat, last_lon = WAYPOINTS_DEG[-1]
            d_last = dist_to(telemetry.position(), last_lat, last_lon)
            assert d_last < 2.0, f"mission finished {d_last:.1f} m from the last waypoint; {wire.summary()}"

            # Cross-check on the wire: the rover drove through every waypoint and stopped at the one with a hold.
            track = wire.of("GLOBAL_POSITION_INT")
            assert track, "no GLOBAL_POSITION_INT recorded on the GCS link"
            for i, (lat, lon) in enumerate(WAYPOINTS_DEG):
                closest = min(distance_m(m.lat * 1e-7, m.lon * 1e-7, lat, lon) for m in track)
                assert closest < 2.0, f"the rover never came within 2 m of waypoint {i} (closest {closest:.1f} m)"
            hold_s = WAYPOINTS[STOP_INDEX][2]
            stop_lat, stop_lon = WAYPOINTS_DEG[STOP_INDEX]
            stopped = longest_stop_s(track, stop_lat, stop_lon)
            print(f"stood still {stopped:.1f} s at waypoint {STOP_INDEX}; elsewhere: "
                  f"{[round(longest_stop_s(track, *wp), 1) for wp in WAYPOINTS_DEG]}")
            assert stopped >= 0.8 * hold_s, \
                f"at waypoint {STOP_INDEX} (hold {hold_s} s) the rover stood still only {stopped:.1f} s (sim time)"

            # Return to launch, and hold on the way: once home, a PX4 rover counts as landed and disarms
            # itself after COM_DISARM_LAND (tests/test_rover_mission_end.py), so the hold comes before that.
            action.return_to_launch()
            wait_mode(telemetry, FlightMode.RETURN_TO_LAUNCH, wire=wire)
            from_home = lambda: dist_to(telemetry.position(), home.latitude_deg, home.longitude_deg)  # noqa: E731
            start = from_home()
            wait_until(lambda: from_home() < start - 3.0, 30.0,
                       lambda: f"RTL: still {from_home():.1f} m from home (from {start:.1f}), mode "
                               f"{telemetry.flight_mode().name}; {wire.summary()}", interval=0.2)
            action.hold()
            wait_mode(telemetry, FlightMode.HOLD, wire=wire)
            wire.wait_sim_s(2.0)                 # its braking from cruise speed
            held_at = from_home()
            wire.wait_sim_s(3.0)
            assert telemetry.armed(), "the rover disarmed by itself on its way home"
            assert abs(from_home() - held_at) < 1.0, f"HOLD did not stop the rover: {held_at:.1f} -> {from_home():.1f} m"
            action.disarm()
            wait_until(lambda: not telemetry.armed(), 3.0, lambda: "telemetry.armed() stays true after disarm()")
    finally:
        wire.close()
