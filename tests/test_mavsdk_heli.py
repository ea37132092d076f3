"""The real MAVSDK 4.x (native ctypes binding, synchronous API) flying the helicopter stack.

MAVSDK listens on `stack.mavsdk_url()`; the autopilot (PX4 personality, MAV_TYPE_HELICOPTER) speaks
first. A pymavlink recorder on the stack's GCS UDP link keeps what the same vehicle streams there
(positions with simulated timestamps, mode heartbeats, mission progress, STATUSTEXT), so that what
MAVSDK reports can be cross-checked on the wire: the orbit was a circle, the mission flew through
every waypoint, the landing was where it was asked for.

Reference mavlink-clients.md sections 3.2, 5 and 6: takeoff() sends NAV_TAKEOFF with NaN (the vehicle
uses MIS_TAKEOFF_ALT), goto_location() sends HOLD then DO_REPOSITION with an AMSL altitude, hold() is
DO_SET_MODE AUTO.LOITER, return_to_launch() is DO_SET_MODE AUTO.RTL, is_mission_finished() needs
MISSION_CURRENT.mission_state COMPLETE.

Runs at speed-up 5 on instance offsets 81-84 (ports of their own), one stack per test. The mission is
flown twice: by a lone helicopter, and by the helicopter of a `--vehicles rover,heli` stack (offsets 87-88),
where it is vehicle 1, starts on the rover's deck and shares the GCS link with the rover.
"""
import contextlib
import math
import time

import pytest
from mavsdk import Vehicle
from mavsdk.plugins.action import Action, OrbitYawBehavior
from mavsdk.plugins.mission_raw import MissionItem as RawItem
from mavsdk.plugins.mission_raw import MissionRaw
from mavsdk.plugins.offboard import Offboard, PositionNedYaw, VelocityNedYaw
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry
from pymavlink import mavutil

from bridge.plants.ugv import UgvParams
from geodesy import distance_m
from tests.mavsdk_driver import WireRecorder, dist_to, mavsdk_system, wait_healthy_and_armable, wait_mode, wait_until

M = mavutil.mavlink
HOME = (39.6766, -104.9619, 1640.0)      # the world origin; a lone helicopter spawns there
EARTH_R = 6378137.0
SPEEDUP = "5"
OFFSET_FLIGHT, OFFSET_OFFBOARD, OFFSET_MISSION, OFFSET_RTL, OFFSET_PAIR = 81, 82, 83, 84, 87
LONE, PAIR = ("heli",), ("rover", "heli")   # --vehicles of the stack the helicopter flies in
POS_TOL_M = 2.0                          # horizontal tolerance of every "arrived" check
ALT_TOL_M = 1.0


def offset_deg(north_m, east_m, origin=HOME):
    lat = origin[0] + math.degrees(north_m / EARTH_R)
    lon = origin[1] + math.degrees(east_m / (EARTH_R * math.cos(math.radians(origin[0]))))
    return lat, lon


def ne_of(lat, lon, origin=HOME):
    """(north, east) metres of a point from origin (small distances)."""
    north = math.radians(lat - origin[0]) * EARTH_R
    east = math.radians(lon - origin[1]) * EARTH_R * math.cos(math.radians(origin[0]))
    return north, east


class HeliWireRecorder(WireRecorder):
    """A WireRecorder that also keeps landed states and command ACKs, and can print the flight."""

    TYPES = WireRecorder.TYPES + ["EXTENDED_SYS_STATE", "COMMAND_ACK"]
    SUMMARY_KINDS = ("HEARTBEAT", "MISSION_CURRENT", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT")
    SUMMARY_TEXTS = 10

    def track_text(self, every_s=2.0):
        """The flight as recorded, one line per every_s simulated seconds (for failure reports)."""
        lines, next_t, mode, seq, landed = [], -1.0, None, None, None
        for m in self.since(0):
            kind = m.get_type()
            if kind == "HEARTBEAT":
                mode = f"{(m.custom_mode >> 16) & 0xFF}.{(m.custom_mode >> 24) & 0xFF}" + \
                    ("A" if m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED else "d")
            elif kind == "MISSION_CURRENT":
                seq = f"{m.seq}/{m.mission_state}"
            elif kind == "EXTENDED_SYS_STATE":
                landed = m.landed_state
            elif kind == "STATUSTEXT":
                lines.append(f"    STATUSTEXT {m.text!r}")
            elif kind == "GLOBAL_POSITION_INT" and m.time_boot_ms / 1000.0 >= next_t:
                next_t = m.time_boot_ms / 1000.0 + every_s
                n, e = ne_of(m.lat * 1e-7, m.lon * 1e-7)
                lines.append(f"  t={m.time_boot_ms / 1000.0:7.1f} N={n:7.1f} E={e:7.1f} "
                             f"rel={m.relative_alt / 1000:6.2f} "
                             f"v=({m.vx / 100:+.1f},{m.vy / 100:+.1f},{m.vz / 100:+.1f}) hdg={m.hdg / 100:5.0f} "
                             f"mode={mode} mission={seq} landed={landed}")
        return "\n".join(lines)


def arm_and_take_off(telemetry, action, altitude_m, wire, timeout=30.0):
    """Arm, takeoff(), wait for the hover at altitude_m above home in HOLD; returns (home, wall seconds)."""
    assert telemetry.health().is_armable, f"not armable before arming: {telemetry.health()}"
    action.arm()
    wait_until(telemetry.armed, 3.0, lambda: f"telemetry.armed() stays false after arm(); {wire.summary()}")
    started = time.monotonic()
    action.takeoff()
    # The rotor runs up for H_RUNUP_TIME (6 s simulated) before the climb; the mode is TAKEOFF meanwhile.
    wait_mode(telemetry, FlightMode.TAKEOFF, 3.0, wire)
    wait_until(lambda: telemetry.flight_mode() == FlightMode.HOLD and
               abs(telemetry.position().relative_altitude_m - altitude_m) < ALT_TOL_M, timeout,
               lambda: f"no hover at {altitude_m} m in HOLD: mode {telemetry.flight_mode().name}, "
                       f"relative altitude {telemetry.position().relative_altitude_m:.2f} m; {wire.summary()}")
    took = time.monotonic() - started
    assert telemetry.in_air(), f"hovering at {telemetry.position().relative_altitude_m:.1f} m but in_air() false"
    assert telemetry.landed_state() == LandedState.IN_AIR, f"landed_state {telemetry.landed_state().name}"
    home = telemetry.home()
    return home, took


def wait_landed_and_disarmed(telemetry, wire, timeout=60.0, what="landing", surface_rel_alt_m=0.0):
    """Landed, then disarmed, at surface_rel_alt_m above home (the ground is below home when home is a deck)."""
    wait_until(lambda: not telemetry.in_air() and telemetry.landed_state() == LandedState.ON_GROUND, timeout,
               lambda: f"{what}: still in_air {telemetry.in_air()} / {telemetry.landed_state().name} at "
                       f"{telemetry.position().relative_altitude_m:.2f} m, mode {telemetry.flight_mode().name}; "
                       f"{wire.summary()}", interval=0.2)
    # COM_DISARM_LAND: an automatic landing disarms a couple of (simulated) seconds after touchdown.
    wait_until(lambda: not telemetry.armed(), 10.0,
               lambda: f"{what}: landed but still armed after 10 s; {wire.summary()}")
    assert abs(telemetry.position().relative_altitude_m - surface_rel_alt_m) < 0.5, \
        f"{what}: 'landed' at relative altitude {telemetry.position().relative_altitude_m:.2f} m, " \
        f"the surface is at {surface_rel_alt_m:+.2f} m"


def closest_m(track, lat, lon):
    return min(distance_m(m.lat * 1e-7, m.lon * 1e-7, lat, lon) for m in track)


def swept_angle_deg(track, centre_lat, centre_lon):
    """Unwrapped angle swept about a centre by a recorded track (degrees, signed)."""
    total, prev = 0.0, None
    for m in track:
        n, e = ne_of(m.lat * 1e-7, m.lon * 1e-7, (centre_lat, centre_lon))
        ang = math.atan2(e, n)
        if prev is not None:
            total += (ang - prev + math.pi) % (2 * math.pi) - math.pi
        prev = ang
    return math.degrees(total)


# --- one flight per test: a stack of its own, MAVSDK, and a recorder on the GCS link --------------------------

@contextlib.contextmanager
def heli_flight(stack_factory, offset, vehicles=LONE):
    """(system, telemetry, wire, report, deferred): `deferred` collects failed expectations found mid-flight, so
    that the rest of the flight is still exercised; they are asserted when the flight is over. The wire
    recorder keeps the helicopter's messages only (other vehicles share the GCS link)."""
    stack = stack_factory(vehicles=vehicles, speedup=SPEEDUP, offset=offset)
    index = vehicles.index("heli")
    wire = HeliWireRecorder(stack.gcs_url(), sysid=stack.sysid(index))
    wire.start()
    report, deferred = [], []
    started = time.monotonic()
    try:
        with mavsdk_system(stack, stack_log_chars=4000, index=index) as system:
            # One Telemetry per test: a new plugin instance starts with every health flag false again.
            telemetry = Telemetry(system)
            wait_healthy_and_armable(telemetry)
            yield system, telemetry, wire, report, deferred
        assert not deferred, "\n".join(deferred)
    finally:
        wire.close()
        print("--- recorded flight (GCS link) ---\n" + wire.track_text())
        print(f"--- {time.monotonic() - started:.1f} s wall ---\n" + "\n".join(report))
        if deferred:
            print("--- failed expectations found mid-flight ---\n" + "\n".join(deferred))


@pytest.mark.timeout(120)
def test_takeoff_goto_hold_orbit_hold_and_land(stack_factory):
    with heli_flight(stack_factory, OFFSET_FLIGHT) as (system, telemetry, wire, report, deferred):
        # MAVSDK's Vehicle enum has no helicopter: MAV_TYPE_HELICOPTER maps to MULTICOPTER.
        assert system.vehicle_type() == Vehicle.MULTICOPTER, \
            f"vehicle type {system.vehicle_type().name}, expected MULTICOPTER (MAV_TYPE_HELICOPTER)"
        action, param = Action(system), Param(system)

        # --- takeoff to 10 m ---------------------------------------------------------------------------
        action.set_takeoff_altitude(10.0)
        assert action.get_takeoff_altitude() == pytest.approx(10.0), "MIS_TAKEOFF_ALT did not stick"
        assert param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(10.0), "MIS_TAKEOFF_ALT param"
        home, took = arm_and_take_off(telemetry, action, 10.0, wire)
        assert distance_m(home.latitude_deg, home.longitude_deg, HOME[0], HOME[1]) < 3.0, \
            f"home {home} is not where the helicopter spawned {HOME}"
        pos = telemetry.position()
        d_up = dist_to(pos, home.latitude_deg, home.longitude_deg)
        assert d_up < POS_TOL_M, f"takeoff drifted {d_up:.1f} m sideways from home"
        report.append(f"takeoff: {took:.1f} s wall to hover, alt {pos.relative_altitude_m:.2f} m "
                      f"(target 10), drift {d_up:.2f} m")

        # --- goto 20 m east at the same AMSL altitude ----------------------------------------------------
        goal = offset_deg(0.0, 20.0, (home.latitude_deg, home.longitude_deg))
        amsl = pos.absolute_altitude_m
        action.goto_location(goal[0], goal[1], amsl, math.nan)
        wait_until(lambda: dist_to(telemetry.position(), *goal) < POS_TOL_M and
                   abs(telemetry.position().absolute_altitude_m - amsl) < ALT_TOL_M, 30.0,
                   lambda: f"goto: still {dist_to(telemetry.position(), *goal):.1f} m from the goal, altitude "
                           f"{telemetry.position().absolute_altitude_m:.1f} (want {amsl:.1f}); mode "
                           f"{telemetry.flight_mode().name}; {wire.summary()}")
        assert telemetry.flight_mode() == FlightMode.HOLD, f"goto ended in {telemetry.flight_mode().name}"
        time.sleep(1.0)
        settled = dist_to(telemetry.position(), *goal)
        report.append(f"goto 20 m: settled {settled:.2f} m from the goal, altitude error "
                      f"{telemetry.position().absolute_altitude_m - amsl:+.2f} m")
        assert settled < POS_TOL_M, f"goto: drifted to {settled:.1f} m from the goal after arriving"

        # --- hold() ------------------------------------------------------------------------------------
        action.hold()
        wait_mode(telemetry, FlightMode.HOLD, wire=wire)
        here = telemetry.position()

        # --- do_orbit: 8 m radius about a point 8 m north, 3 m/s ---------------------------------------
        centre = offset_deg(8.0, 0.0, (here.latitude_deg, here.longitude_deg))
        mark = wire.mark()
        action.do_orbit(8.0, 3.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, centre[0], centre[1],
                        here.absolute_altitude_m)
        wait_until(lambda: abs(swept_angle_deg(wire.of("GLOBAL_POSITION_INT", mark), *centre)) > 300, 40.0,
                   lambda: f"orbit: swept only {swept_angle_deg(wire.of('GLOBAL_POSITION_INT', mark), *centre):.0f}"
                           f" deg about the centre; at {dist_to(telemetry.position(), *centre):.1f} m from it; "
                           f"{wire.summary()}", interval=0.2)
        track = wire.of("GLOBAL_POSITION_INT", mark)
        radii = [distance_m(m.lat * 1e-7, m.lon * 1e-7, *centre) for m in track]
        alts = [m.relative_alt / 1000.0 for m in track]
        report.append(f"do_orbit r=8 at 3 m/s: radius {min(radii):.2f}..{max(radii):.2f} m, altitude "
                      f"{min(alts):.2f}..{max(alts):.2f} m, swept {swept_angle_deg(track, *centre):.0f} deg")
        assert max(abs(r - 8.0) for r in radii) < POS_TOL_M, \
            f"orbit radius left 8 +- {POS_TOL_M} m: {min(radii):.2f}..{max(radii):.2f}"
        assert max(abs(a - 10.0) for a in alts) < ALT_TOL_M + 0.5, f"orbit altitude {min(alts)}..{max(alts)}"

        # --- hold() ends the orbit: the helicopter brakes and stays where it is ----------------------------
        action.hold()
        wait_mode(telemetry, FlightMode.HOLD, wire=wire)
        wire.wait_sim_s(8.0)            # braking from 3 m/s
        mark = wire.mark()
        wire.wait_sim_s(8.0)
        still = wire.of("GLOBAL_POSITION_INT", mark)
        assert still, "no GLOBAL_POSITION_INT on the wire while holding"
        spread = max(distance_m(m.lat * 1e-7, m.lon * 1e-7, still[0].lat * 1e-7, still[0].lon * 1e-7)
                     for m in still)
        speed = max(math.hypot(m.vx, m.vy) / 100.0 for m in still)
        report.append(f"hold after orbit: moved {spread:.2f} m in 8 s simulated, max speed {speed:.2f} m/s")
        if not (spread < POS_TOL_M and speed < 1.0):
            deferred.append(f"hold() after do_orbit did not stop the orbit: moved {spread:.1f} m in 8 s "
                            f"simulated, max speed {speed:.1f} m/s, swept "
                            f"{swept_angle_deg(still, *centre):.0f} deg about the orbit centre; {wire.summary()}")

        # --- land() where it is ------------------------------------------------------------------------
        mark = wire.mark()
        action.land()
        wait_mode(telemetry, FlightMode.LAND, wire=wire)
        wait_until(lambda: telemetry.landed_state() == LandedState.LANDING, 5.0,
                   lambda: f"landed_state {telemetry.landed_state().name} during land(); {wire.summary()}")
        over = wire.of("GLOBAL_POSITION_INT", mark)[0]
        wait_landed_and_disarmed(telemetry, wire, timeout=45.0, what="land()")
        d_land = dist_to(telemetry.position(), over.lat * 1e-7, over.lon * 1e-7)
        report.append(f"land(): touched down {d_land:.2f} m from where land() was sent")
        assert d_land < POS_TOL_M + 1.0, f"land() touched down {d_land:.1f} m from where it was commanded"
        assert "Landed" in wire.statustexts(mark), f"no 'Landed' STATUSTEXT: {wire.statustexts(mark)}"


# --- mission flown through mission_raw: three waypoints, a helix, a landing -----------------------------------

# (north m, east m, relative altitude m) from the world origin.
MISSION_WPS = [(15.0, 20.0, 10.0), (15.0, 0.0, 10.0), (0.0, -10.0, 12.0)]
ORBIT_CENTRE = (6.0, -10.0)           # 6 m from the last waypoint: it starts on the circle
ORBIT_RADIUS, ORBIT_TURNS, ORBIT_TOP = 6.0, 1.0, 14.0      # a helix: 12 m -> 14 m
LAND_AT = (5.0, 5.0)


def raw_item(seq, command, lat=0.0, lon=0.0, alt=0.0, p1=0.0, p2=0.0, p3=0.0, p4=0.0,
             frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    return RawItem(seq=seq, frame=frame, command=command, current=int(seq == 0), autocontinue=1,
                   param1=p1, param2=p2, param3=p3, param4=p4, x=round(lat * 1e7), y=round(lon * 1e7), z=alt,
                   mission_type=0)


def mission_items():
    items = []
    for n, e, alt in MISSION_WPS:
        lat, lon = offset_deg(n, e)
        items.append(raw_item(len(items), M.MAV_CMD_NAV_WAYPOINT, lat, lon, alt, p1=0.0, p2=1.0, p4=math.nan))
    lat, lon = offset_deg(*ORBIT_CENTRE)
    # LOITER_TURNS: p1 turns, p3 radius (+ = clockwise), p4 exit (0 = from the centre), z the end altitude.
    items.append(raw_item(len(items), M.MAV_CMD_NAV_LOITER_TURNS, lat, lon, ORBIT_TOP, p1=ORBIT_TURNS,
                          p3=ORBIT_RADIUS))
    lat, lon = offset_deg(*LAND_AT)
    items.append(raw_item(len(items), M.MAV_CMD_NAV_LAND, lat, lon, 0.0, p4=math.nan))
    return items


def _current_seq_per_sample(wire, mark, track):
    """For each GLOBAL_POSITION_INT in track, the MISSION_CURRENT.seq last seen before it on the wire."""
    ids = {id(m) for m in track}
    seq, out = None, []
    for m in wire.since(mark):
        kind = m.get_type()
        if kind == "MISSION_CURRENT":
            seq = m.seq
        elif kind == "GLOBAL_POSITION_INT" and id(m) in ids:
            out.append(seq)
    return out


@pytest.mark.timeout(150)
@pytest.mark.parametrize("vehicles, offset", [(LONE, OFFSET_MISSION), (PAIR, OFFSET_PAIR)], ids=["heli", "rover,heli"])
def test_mission_raw_waypoints_helix_and_land(stack_factory, vehicles, offset):
    with heli_flight(stack_factory, offset, vehicles) as (system, telemetry, wire, report, deferred):
        assert system.vehicle_type() == Vehicle.MULTICOPTER, f"MAVSDK sees a {system.vehicle_type().name}"
        ground_rel_m = -UgvParams().deck_height_m if "rover" in vehicles else 0.0   # home is the deck, or the ground
        action, mission_raw = Action(system), MissionRaw(system)
        action.set_takeoff_altitude(10.0)
        arm_and_take_off(telemetry, action, 10.0, wire)

        items = mission_items()
        mission_raw.upload_mission(items)
        down = mission_raw.download_mission()
        assert [(it.command, it.frame, it.x, it.y, it.z, it.param1, it.param3) for it in down] == \
            [(it.command, it.frame, it.x, it.y, it.z, it.param1, it.param3) for it in items], \
            f"downloaded mission differs from the upload: {[str(it) for it in down]}"
        mark = wire.mark()
        mission_raw.start_mission()
        wait_mode(telemetry, FlightMode.MISSION, wire=wire)
        land_seq = len(items) - 1
        land_lat, land_lon = offset_deg(*LAND_AT)
        # Waypoints and helix first: about 40 s simulated (three 10-20 m legs at 5 m/s, one helix turn).
        wait_until(lambda: mission_raw.mission_progress().current >= land_seq, 40.0,
                   lambda: f"the NAV_LAND item never became current; progress {mission_raw.mission_progress()}, "
                           f"{wire.summary()}", interval=0.2)
        track = wire.of("GLOBAL_POSITION_INT", mark)
        for i, (n, e, alt) in enumerate(MISSION_WPS):
            lat, lon = offset_deg(n, e)
            near = [m for m in track if distance_m(m.lat * 1e-7, m.lon * 1e-7, lat, lon) < POS_TOL_M]
            closest = closest_m(track, lat, lon)
            assert near, f"never came within {POS_TOL_M} m of waypoint {i} (closest {closest:.1f} m)"
            alt_err = min(abs(m.relative_alt / 1000.0 - alt) for m in near)
            report.append(f"mission wp{i}: closest {closest:.2f} m, altitude error there {alt_err:.2f} m")
            assert alt_err < ALT_TOL_M, f"waypoint {i} passed {alt_err:.1f} m off its altitude {alt} m"
        orbit = [m for m, c in zip(track, _current_seq_per_sample(wire, mark, track)) if c == 3]
        assert orbit, "no position samples while the LOITER_TURNS item was current"
        c_lat, c_lon = offset_deg(*ORBIT_CENTRE)
        radii = [distance_m(m.lat * 1e-7, m.lon * 1e-7, c_lat, c_lon) for m in orbit]
        swept = swept_angle_deg(orbit, c_lat, c_lon)
        top = max(m.relative_alt / 1000.0 for m in orbit)
        report.append(f"mission helix: radius {min(radii):.2f}..{max(radii):.2f} m, swept {swept:.0f} deg, "
                      f"top {top:.2f} m (want {ORBIT_TOP})")
        assert max(abs(r - ORBIT_RADIUS) for r in radii) < POS_TOL_M, \
            f"LOITER_TURNS radius {min(radii):.2f}..{max(radii):.2f}, want {ORBIT_RADIUS} +- {POS_TOL_M}"
        assert abs(swept) > 0.8 * 360 * ORBIT_TURNS, f"LOITER_TURNS swept only {swept:.0f} deg"
        assert swept > 0, f"LOITER_TURNS with a positive radius must turn clockwise (swept {swept:.0f} deg)"
        assert abs(top - ORBIT_TOP) < ALT_TOL_M, f"helix top at {top:.2f} m, want {ORBIT_TOP}"

        # NAV_LAND: fly over its point, descend (14 m at 0.5 m/s), touch down, finish, disarm.
        at_land_item = telemetry.position()
        d_start = dist_to(at_land_item, land_lat, land_lon)
        report.append(f"NAV_LAND item current at {d_start:.1f} m from its point, "
                      f"{at_land_item.relative_altitude_m:.1f} m up")

        def land_progress():
            p = telemetry.position()
            return (f"is_mission_finished() still false; progress {mission_raw.mission_progress()}; "
                    f"{dist_to(p, land_lat, land_lon):.1f} m from the NAV_LAND point at {LAND_AT} N/E "
                    f"(was {d_start:.1f} m when the item became current), {p.relative_altitude_m:.1f} m up "
                    f"(was {at_land_item.relative_altitude_m:.1f}); {wire.summary()}")
        took = wait_until(mission_raw.is_mission_finished, 50.0, land_progress, interval=0.2)
        wait_landed_and_disarmed(telemetry, wire, what="mission NAV_LAND", surface_rel_alt_m=ground_rel_m)
        assert wire.statustexts(mark).count("Mission finished") == 1, \
            f"expected one 'Mission finished': {wire.statustexts(mark)}"
        reached = [m.seq for m in wire.of("MISSION_ITEM_REACHED", mark)]
        assert reached == list(range(len(items))), f"MISSION_ITEM_REACHED seqs {reached}"
        d_land = dist_to(telemetry.position(), land_lat, land_lon)
        report.append(f"mission: landed {took:.1f} s wall after the NAV_LAND item began, {d_land:.2f} m from "
                      f"its point")
        assert d_land < POS_TOL_M, f"NAV_LAND touched down {d_land:.1f} m from its point"


@pytest.mark.timeout(150)
def test_return_to_launch_climbs_flies_home_and_lands(stack_factory):
    with heli_flight(stack_factory, OFFSET_RTL) as (system, telemetry, wire, report, deferred):
        action = Action(system)
        action.set_return_to_launch_altitude(14.0)
        assert action.get_return_to_launch_altitude() == pytest.approx(14.0), "RTL_RETURN_ALT did not stick"
        action.set_takeoff_altitude(10.0)
        home, _ = arm_and_take_off(telemetry, action, 10.0, wire)
        assert dist_to(telemetry.position(), home.latitude_deg, home.longitude_deg) < POS_TOL_M, \
            f"home {home} was not set where the helicopter armed"
        away = offset_deg(-12.0, 8.0, (home.latitude_deg, home.longitude_deg))
        action.goto_location(away[0], away[1], telemetry.position().absolute_altitude_m, math.nan)
        wait_until(lambda: dist_to(telemetry.position(), *away) < POS_TOL_M, 30.0,
                   lambda: f"goto before RTL: {dist_to(telemetry.position(), *away):.1f} m; {wire.summary()}")
        time.sleep(0.5)
        mark = wire.mark()
        action.return_to_launch()
        wait_mode(telemetry, FlightMode.RETURN_TO_LAUNCH, wire=wire)
        # 4 m climb, 14 m transit, 14 m descent at 0.5 m/s: about 45 s simulated.
        wait_landed_and_disarmed(telemetry, wire, timeout=45.0, what="RTL")
        track = wire.of("GLOBAL_POSITION_INT", mark)
        top = max(m.relative_alt / 1000.0 for m in track)
        d_home = dist_to(telemetry.position(), home.latitude_deg, home.longitude_deg)
        report.append(f"RTL: cruise top {top:.2f} m (RTL_RETURN_ALT 14), landed {d_home:.2f} m from home")
        assert abs(top - 14.0) < ALT_TOL_M, f"RTL cruise altitude {top:.2f} m, RTL_RETURN_ALT is 14 m"
        # Climb first, then fly: at 13 m the helicopter is still near where RTL began.
        climbed = next(m for m in track if m.relative_alt / 1000.0 > 13.0)
        d_climb = distance_m(climbed.lat * 1e-7, climbed.lon * 1e-7, *away)
        report.append(f"RTL: {d_climb:.2f} m from the RTL start when it passed 13 m")
        assert d_climb < POS_TOL_M + 1.0, f"RTL flew {d_climb:.1f} m towards home before reaching RTL altitude"
        assert d_home < POS_TOL_M, f"RTL landed {d_home:.1f} m from home"
        assert any("RTL" in t for t in wire.statustexts(mark)), f"no RTL STATUSTEXT: {wire.statustexts(mark)}"


# --- offboard ---------------------------------------------------------------------------------------------

@pytest.mark.timeout(120)
def test_offboard_position_and_velocity_then_land(stack_factory):
    with heli_flight(stack_factory, OFFSET_OFFBOARD) as (system, telemetry, wire, report, deferred):
        action, offboard = Action(system), Offboard(system)
        action.set_takeoff_altitude(8.0)
        home, _ = arm_and_take_off(telemetry, action, 8.0, wire)

        # Offboard needs a setpoint before start(); MAVSDK then streams it at 20 Hz.
        start = telemetry.position_velocity_ned().position
        target = (start.north_m + 10.0, start.east_m - 6.0, start.down_m - 2.0)
        offboard.set_position_ned(PositionNedYaw(*target, 0.0))
        offboard.start()
        wait_mode(telemetry, FlightMode.OFFBOARD, wire=wire)
        assert offboard.is_active(), "offboard.is_active() false after start()"

        def err():
            p = telemetry.position_velocity_ned().position
            return math.hypot(p.north_m - target[0], p.east_m - target[1]), p.down_m - target[2]
        wait_until(lambda: err()[0] < 1.0 and abs(err()[1]) < 0.5, 30.0,
                   lambda: f"offboard position: horizontal error {err()[0]:.2f} m, down error {err()[1]:+.2f} m"
                           f"; mode {telemetry.flight_mode().name}; {wire.summary()}")
        time.sleep(1.0)
        h, v = err()
        report.append(f"offboard position step (10 N, -6 E, 2 up): settled error {h:.2f} m horiz, {v:+.2f} m down")
        assert h < 1.0 and abs(v) < 0.5, f"offboard position drifted off the setpoint: {h:.2f} m / {v:+.2f} m"

        # Velocity setpoint: 2 m/s east, level.
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 2.0, 0.0, 0.0))
        wire.wait_sim_s(7.0)                                  # past the acceleration
        samples = []
        for _ in range(10):
            samples.append(telemetry.velocity_ned())
            time.sleep(0.1)
        ve = sum(s.east_m_s for s in samples) / len(samples)
        vn = sum(s.north_m_s for s in samples) / len(samples)
        vd = sum(s.down_m_s for s in samples) / len(samples)
        report.append(f"offboard velocity 2 m/s east: measured E {ve:.2f} N {vn:+.2f} D {vd:+.2f} m/s")
        assert abs(ve - 2.0) < 0.5 and abs(vn) < 0.5 and abs(vd) < 0.5, \
            f"velocity setpoint 0/2/0 m/s NED flown as {vn:.2f}/{ve:.2f}/{vd:.2f}; {wire.summary()}"
        assert telemetry.flight_mode() == FlightMode.OFFBOARD, f"mode {telemetry.flight_mode().name}"

        # stop(): MAVSDK switches to HOLD; the helicopter brakes and stays.
        offboard.stop()
        wait_mode(telemetry, FlightMode.HOLD, wire=wire)
        assert not offboard.is_active(), "offboard.is_active() still true after stop()"
        wire.wait_sim_s(8.0)                                  # braking from 2 m/s
        p0 = telemetry.position()
        wire.wait_sim_s(8.0)
        moved = dist_to(telemetry.position(), p0.latitude_deg, p0.longitude_deg)
        report.append(f"hold after offboard: moved {moved:.2f} m in 8 s simulated")
        assert moved < 1.0, f"after offboard.stop() the helicopter kept moving ({moved:.1f} m in 8 s simulated)"
        assert telemetry.in_air(), "fell out of the air after offboard.stop()"
        assert not any("Offboard setpoints lost" in t for t in wire.statustexts()), \
            f"offboard-loss failsafe fired: {wire.statustexts()}"

        action.land()
        wait_mode(telemetry, FlightMode.LAND, wire=wire)
        wait_landed_and_disarmed(telemetry, wire, timeout=45.0, what="land() after offboard")
