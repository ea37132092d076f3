"""Offboard control of the helicopter beyond NED position / velocity, and goto right after takeoff,
flown by the real MAVSDK 4.x (offboard and action plugins) with pymavlink where the wire is clearer.

One `--vehicles rover,heli` stack for the module (speed-up 8, about 20 s wall in all): the helicopter
(vehicle 1, on the rover's deck) flies every test in turn, each starting where the last one left it;
the rover is there to refuse attitude setpoints. pymavlink recorders (the helicopter on the GCS UDP
link, the rover on its TCP link) keep what they stream (GLOBAL_POSITION_INT, ATTITUDE, HEARTBEAT,
STATUSTEXT, COMMAND_ACK), so outcomes are read off the wire.

What MAVSDK sends (its offboard plugin): set_velocity_body() is SET_POSITION_TARGET_LOCAL_NED in
MAV_FRAME_BODY_NED, type_mask 0x5C7 (position, acceleration and yaw ignored: velocity forward / right /
down plus yaw_rate); set_attitude() is SET_ATTITUDE_TARGET type_mask 0x07 (body rates ignored: q from
roll / pitch / yaw, thrust 0..1); set_attitude_rate() is type_mask 0x80 (attitude ignored). Each is
streamed at 20 Hz, and offboard start() is DO_SET_MODE OFFBOARD, which needs a fresh setpoint of any
of these kinds. goto_location() is HOLD then DO_REPOSITION with an AMSL altitude.
"""
import math
import threading
import time

import pytest
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Attitude, AttitudeRate, Offboard, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode, Telemetry
from pymavlink import mavutil

from geodesy import distance_m
from tests.conftest import start_stack
from tests.mavsdk_driver import WireRecorder, dist_to, mavsdk_system, wait_healthy_and_armable, wait_mode, wait_until

pytestmark = pytest.mark.timeout(120)
M = mavutil.mavlink
SPEEDUP = "8"
VEHICLES = ("rover", "heli")
HELI = 1                                 # the helicopter's vehicle index
TAKEOFF_ALT_M = 6.0
HOVER_THRUST = 0.5                       # MPC_THR_HOVER: the normalised thrust of a hover
PX4_OFFBOARD = 6                         # PX4 custom main mode


def offset_deg(north_m, east_m, origin):
    lat = origin[0] + math.degrees(north_m / 6378137.0)
    lon = origin[1] + math.degrees(east_m / (6378137.0 * math.cos(math.radians(origin[0]))))
    return lat, lon


def heading_deg(telemetry):
    return telemetry.heading().heading_deg


def wrap180(deg):
    return (deg + 180.0) % 360.0 - 180.0


class Wire(WireRecorder):
    TYPES = WireRecorder.TYPES + ["ATTITUDE", "COMMAND_ACK"]


class Flight:
    """The module's stack, its MAVSDK system and plugins, and the two vehicles' recorders."""

    def __init__(self, stack, system, wire, rover_wire):
        self.stack, self.system, self.wire, self.rover_wire = stack, system, wire, rover_wire
        self.telemetry, self.action, self.offboard = Telemetry(system), Action(system), Offboard(system)

    def track(self, mark, kind="GLOBAL_POSITION_INT"):
        return self.wire.of(kind, mark)

    def velocity_ned(self, seconds=1.0):
        """Mean (north, east, down) velocity over the next `seconds` of simulated time, from the wire."""
        mark = self.wire.wait_sim_s(0.0)
        self.wire.wait_sim_s(seconds)
        track = self.track(mark)
        assert track, "no GLOBAL_POSITION_INT on the wire"
        return tuple(sum(getattr(m, f) for m in track) / len(track) / 100.0 for f in ("vx", "vy", "vz"))

    def offboard_hold_level(self, seconds=3.0):
        """Back to a level hover in HOLD (stops MAVSDK's setpoint stream)."""
        self.offboard.stop()
        wait_mode(self.telemetry, FlightMode.HOLD, wire=self.wire)
        self.wire.wait_sim_s(seconds)

    def assert_no_offboard_loss(self, mark):
        lost = [t for t in self.wire.statustexts(mark) if "Offboard setpoints lost" in t]
        assert not lost, f"the offboard-loss failsafe fired although setpoints streamed: {lost}"


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("offboard_heli")
    stack = start_stack(str(tmp), vehicles=VEHICLES, speedup=SPEEDUP)
    wire = Wire(stack.gcs_url(), sysid=stack.sysid(HELI))       # the helicopter on the GCS UDP link
    rover_wire = Wire(stack.tcp_url(0), sysid=stack.sysid(0))     # the rover on its TCP link
    wire.start()
    rover_wire.start()
    started = time.monotonic()
    try:
        with mavsdk_system(stack, stack_log_chars=3000, index=HELI) as system:
            f = Flight(stack, system, wire, rover_wire)
            wait_healthy_and_armable(f.telemetry)
            yield f
    finally:
        wire.close()
        rover_wire.close()
        stack.stop()
        print(f"--- module: {time.monotonic() - started:.1f} s wall ---")


def test_goto_right_after_takeoff_climbs_then_flies_to_the_target(flight):
    """goto_location() while the rotor still spools up: climb to the takeoff altitude, then fly there."""
    t, action, wire = flight.telemetry, flight.action, flight.wire
    action.set_takeoff_altitude(TAKEOFF_ALT_M)
    action.arm()
    wait_until(t.armed, 3.0, lambda: f"not armed; {wire.summary()}")
    home = t.home()
    goal = offset_deg(12.0, 8.0, (home.latitude_deg, home.longitude_deg))
    goal_amsl = home.absolute_altitude_m + TAKEOFF_ALT_M
    mark = wire.mark()
    action.takeoff()
    action.goto_location(goal[0], goal[1], goal_amsl, math.nan)        # at once: still spooling up on the deck
    assert t.position().relative_altitude_m < 0.5, "the goto was meant to arrive before the climb began"
    wait_until(lambda: dist_to(t.position(), *goal) < 1.5 and abs(t.position().absolute_altitude_m - goal_amsl) < 1.0,
               40.0, lambda: f"goto after takeoff: {dist_to(t.position(), *goal):.1f} m from the goal at "
                             f"{t.position().relative_altitude_m:.1f} m up, mode {t.flight_mode().name}; "
                             f"{wire.summary()}", interval=0.1)
    assert t.flight_mode() == FlightMode.HOLD, f"mode {t.flight_mode().name}"
    track = flight.track(mark)
    # PX4 finishes the climb first: near the takeoff altitude it is still over the deck.
    top = next(m for m in track if m.relative_alt / 1000.0 > TAKEOFF_ALT_M - 0.7)
    sideways = distance_m(top.lat * 1e-7, top.lon * 1e-7, home.latitude_deg, home.longitude_deg)
    print(f"\n[goto after takeoff] {sideways:.2f} m off the deck at {top.relative_alt / 1000:.1f} m up; arrived "
          f"{dist_to(t.position(), *goal):.2f} m from the goal")
    assert sideways < 1.5, f"flew {sideways:.1f} m towards the goal before finishing the climb"
    assert any("Takeoff complete" in text for text in wire.statustexts(mark)), wire.statustexts(mark)


def test_offboard_body_velocity_yaw_rate_and_forward(flight):
    """set_velocity_body(): offboard starts on it alone; yawspeed turns the heading; forward flies the nose."""
    t, offboard, wire = flight.telemetry, flight.offboard, flight.wire
    mark = wire.mark()
    offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0))
    offboard.start()                                       # accepted: a body-frame setpoint is a setpoint
    wait_mode(t, FlightMode.OFFBOARD, wire=wire)
    h0 = heading_deg(t)
    wire.wait_sim_s(3.0)
    turned = wrap180(heading_deg(t) - h0)
    print(f"\n[body velocity] yawspeed 30 deg/s for 3 s: turned {turned:+.0f} deg")
    assert 60.0 < turned < 120.0, f"yawspeed 30 deg/s for 3 s simulated turned the heading {turned:+.0f} deg"

    # Face east (NED velocity with yaw 90), then fly 2 m/s "forward" in the body frame.
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
    wait_until(lambda: abs(wrap180(heading_deg(t) - 90.0)) < 3.0, 10.0,
               lambda: f"heading {heading_deg(t):.0f}, wanted 90")
    offboard.set_velocity_body(VelocityBodyYawspeed(2.0, 0.0, 0.0, 0.0))
    wire.wait_sim_s(3.0)
    vn, ve, vd = flight.velocity_ned(1.5)
    print(f"[body velocity] forward 2 m/s facing east: N {vn:+.2f} E {ve:+.2f} D {vd:+.2f} m/s")
    assert abs(ve - 2.0) < 0.4 and abs(vn) < 0.4 and abs(vd) < 0.4, \
        f"forward 2 m/s facing east flown as N {vn:+.2f} E {ve:+.2f} D {vd:+.2f} m/s"
    assert abs(wrap180(heading_deg(t) - 90.0)) < 5.0, f"heading drifted to {heading_deg(t):.0f} with yawspeed 0"
    flight.assert_no_offboard_loss(mark)


def test_body_frames_on_the_wire(flight):
    """pymavlink: BODY_FRD velocity right (facing east: south), BODY_OFFSET_NED position offsets (ahead)."""
    t, wire = flight.telemetry, flight.wire
    flight.offboard_hold_level(2.0)
    link = mavutil.mavlink_connection(flight.stack.tcp_url(HELI), source_system=251, source_component=190,
                                      dialect="common")
    ts = flight.stack.sysid(HELI)
    current = {"frame": M.MAV_FRAME_BODY_FRD, "mask": 0b110111000111, "xyz": (0, 0, 0), "v": (0.0, 1.5, 0.0)}
    stop = threading.Event()

    def stream():
        while not stop.is_set():
            c = current
            link.mav.set_position_target_local_ned_send(0, ts, 1, c["frame"], c["mask"], *c["xyz"], *c["v"],
                                                        0, 0, 0, 0, 0)
            time.sleep(0.05)
    sender = threading.Thread(target=stream, daemon=True)
    sender.start()
    try:
        time.sleep(0.2)
        mark = wire.mark()
        link.mav.command_long_send(ts, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                   PX4_OFFBOARD, 0, 0, 0, 0, 0)
        wait_mode(t, FlightMode.OFFBOARD, wire=wire)
        wire.wait_sim_s(3.0)
        vn, ve, vd = flight.velocity_ned(1.0)
        print(f"\n[BODY_FRD] 1.5 m/s right facing east: N {vn:+.2f} E {ve:+.2f} D {vd:+.2f} m/s")
        assert vn < -1.0 and abs(ve) < 0.5, f"BODY_FRD 1.5 m/s right facing east flown as N {vn:+.2f} E {ve:+.2f}"
        # A position offset of 3 m ahead, 1 m up (BODY_OFFSET_NED, velocity ignored), sent once a stream
        # step: a target that keeps its distance ahead, so the helicopter flies east and climbs.
        start = t.position()
        current = {"frame": M.MAV_FRAME_BODY_OFFSET_NED, "mask": 0b110111111000, "xyz": (3.0, 0.0, -1.0),
                   "v": (0, 0, 0)}
        wire.wait_sim_s(3.0)
        p = t.position()
        north, east = (math.radians(p.latitude_deg - start.latitude_deg) * 6378137.0,
                       math.radians(p.longitude_deg - start.longitude_deg) * 6378137.0
                       * math.cos(math.radians(p.latitude_deg)))
        climbed = p.absolute_altitude_m - start.absolute_altitude_m
        print(f"[BODY_OFFSET_NED] 3 ahead / 1 up for 3 s: N {north:+.1f} E {east:+.1f} up {climbed:+.1f} m")
        assert east > 3.0 and abs(north) < 0.5 * east and climbed > 1.0, \
            f"BODY_OFFSET_NED 3 m ahead / 1 m up for 3 s: moved N {north:+.1f} E {east:+.1f} m, climbed {climbed:+.1f} m"
        flight.assert_no_offboard_loss(mark)
    finally:
        stop.set()
        sender.join(timeout=1)
        link.mav.command_long_send(ts, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                   4, 3, 0, 0, 0, 0)           # AUTO.LOITER
        wait_mode(t, FlightMode.HOLD, wire=wire)
        link.close()


def test_offboard_attitude_roll_moves_sideways_and_thrust_climbs(flight):
    """set_attitude(): offboard starts on it alone; a roll tilt accelerates right; thrust > hover climbs."""
    t, offboard, wire = flight.telemetry, flight.offboard, flight.wire
    wire.wait_sim_s(3.0)
    yaw = heading_deg(t)                                  # facing east: right is south
    mark = wire.mark()
    offboard.set_attitude(Attitude(12.0, 0.0, yaw, HOVER_THRUST))
    offboard.start()
    wait_mode(t, FlightMode.OFFBOARD, wire=wire)
    wire.wait_sim_s(2.5)
    roll = math.degrees(wire.latest("ATTITUDE").roll)
    print(f"\n[attitude] roll 12 deg: flown {roll:.1f} deg")
    assert abs(roll - 12.0) < 3.0, f"attitude roll 12 deg flown as {roll:.1f} deg"
    vn, ve, vd = flight.velocity_ned(0.5)
    right = -math.sin(math.radians(yaw)) * vn + math.cos(math.radians(yaw)) * ve
    print(f"[attitude] after 3 s at 12 deg: {right:+.2f} m/s right, climb {-vd:+.2f} m/s")
    assert right > 1.0, f"12 deg of roll for 3 s: only {right:+.2f} m/s to the right (N {vn:+.2f} E {ve:+.2f})"
    assert abs(vd) < 0.8, f"hover thrust at 12 deg of roll: climb rate {-vd:+.2f} m/s"

    # Level (plus the hover roll trim the tail needs), thrust 0.6: it climbs.
    alt0 = t.position().relative_altitude_m
    offboard.set_attitude(Attitude(4.5, 0.0, yaw, 0.6))
    wire.wait_sim_s(3.0)
    vn, ve, vd = flight.velocity_ned(0.5)
    climbed = t.position().relative_altitude_m - alt0
    print(f"[attitude] thrust 0.6 for 3 s: climb {-vd:+.2f} m/s, climbed {climbed:+.2f} m")
    assert vd < -0.8 and climbed > 1.5, f"thrust 0.6: climb rate {-vd:+.2f} m/s, climbed {climbed:+.2f} m"
    flight.assert_no_offboard_loss(mark)
    flight.offboard_hold_level(4.0)
    assert t.in_air(), "fell out of the air after the attitude setpoints"


def test_offboard_attitude_rate_turns_and_rolls(flight):
    """set_attitude_rate(): offboard starts on it alone; the body rates are flown, the thrust holds height."""
    t, offboard, wire = flight.telemetry, flight.offboard, flight.wire
    mark = wire.mark()
    h0, alt0 = heading_deg(t), t.position().relative_altitude_m
    offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 40.0, HOVER_THRUST))
    offboard.start()
    wait_mode(t, FlightMode.OFFBOARD, wire=wire)
    begin = wire.wait_sim_s(0.5)
    wire.wait_sim_s(1.5)
    rates = [math.degrees(m.yawspeed) for m in flight.track(begin, "ATTITUDE")]

    yawspeed = sum(rates) / len(rates)
    print(f"\n[rates] yaw 40 deg/s flown {yawspeed:.1f} deg/s")
    assert 30.0 < yawspeed < 50.0, f"yaw rate 40 deg/s flown as {yawspeed:.1f} deg/s (mean of {len(rates)})"
    turned = wrap180(heading_deg(t) - h0)
    assert turned > 40.0, f"yaw rate 40 deg/s: heading turned {turned:+.0f} deg"
    # A roll-rate pulse: +15 deg/s for 1 s rolls about 15 deg right, then back.
    roll0 = math.degrees(wire.latest("ATTITUDE").roll)
    offboard.set_attitude_rate(AttitudeRate(15.0, 0.0, 0.0, HOVER_THRUST))
    wire.wait_sim_s(1.0)
    rolled = math.degrees(wire.latest("ATTITUDE").roll) - roll0
    offboard.set_attitude_rate(AttitudeRate(-15.0, 0.0, 0.0, HOVER_THRUST))
    wire.wait_sim_s(1.0)
    print(f"[rates] roll 15 deg/s for 1 s rolled {rolled:+.1f} deg")
    assert 8.0 < rolled < 22.0, f"roll rate 15 deg/s for 1 s rolled {rolled:+.1f} deg"
    flight.assert_no_offboard_loss(mark)
    flight.offboard_hold_level(3.0)
    assert abs(t.position().relative_altitude_m - alt0) < 3.0, "hover thrust in rate mode lost or gained height"
    assert t.in_air()


def test_goto_while_climbing_after_takeoff_finishes_the_climb_first(flight):
    """Land, take off again, and goto_location() half way up: the climb ends at the takeoff altitude first."""
    t, action, wire = flight.telemetry, flight.action, flight.wire
    action.land()
    wait_until(lambda: not t.armed(), 60.0, lambda: f"land(): still armed at {t.position().relative_altitude_m:.1f} m, "
                                                    f"mode {t.flight_mode().name}; {wire.summary()}", interval=0.1)
    ground = t.position()
    action.arm()
    wait_until(t.armed, 3.0, lambda: f"not armed; {wire.summary()}")
    action.takeoff()
    wait_until(lambda: t.position().absolute_altitude_m - ground.absolute_altitude_m > 2.0, 20.0,
               lambda: f"no climb: {t.position().relative_altitude_m:.1f} m; {wire.summary()}", interval=0.05)
    sent_at = t.position()
    goal = offset_deg(-10.0, 0.0, (sent_at.latitude_deg, sent_at.longitude_deg))
    goal_amsl = t.home().absolute_altitude_m + TAKEOFF_ALT_M + 2.0
    mark = wire.mark()
    action.goto_location(goal[0], goal[1], goal_amsl, math.nan)
    wait_until(lambda: dist_to(t.position(), *goal) < 1.5 and abs(t.position().absolute_altitude_m - goal_amsl) < 1.0,
               30.0, lambda: f"goto while climbing: {dist_to(t.position(), *goal):.1f} m from the goal at "
                             f"{t.position().relative_altitude_m:.1f} m up, mode {t.flight_mode().name}; "
                             f"{wire.summary()}", interval=0.1)
    top = next(m for m in flight.track(mark) if m.relative_alt / 1000.0 > TAKEOFF_ALT_M - 0.7)
    sideways = distance_m(top.lat * 1e-7, top.lon * 1e-7, sent_at.latitude_deg, sent_at.longitude_deg)
    print(f"\n[goto while climbing] sent at {sent_at.relative_altitude_m:.1f} m up; {sideways:.2f} m aside at "
          f"{top.relative_alt / 1000:.1f} m")
    assert sideways < 1.5, f"flew {sideways:.1f} m towards the goal before finishing the climb"


def test_rover_refuses_attitude_setpoints(flight):
    """A ground rover: SET_ATTITUDE_TARGET is refused with a STATUSTEXT, and OFFBOARD is not entered on it."""
    rover, ts = flight.rover_wire, flight.stack.sysid(0)
    mav = rover.client.mav
    mark = rover.mark()
    for _ in range(5):
        mav.set_attitude_target_send(0, ts, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)
        time.sleep(0.02)
    text = rover.wait("STATUSTEXT", lambda m: "SET_ATTITUDE_TARGET refused" in m.text, 3.0, since=mark)
    assert "rover" in text.text, text.text
    assert len([m for m in rover.of("STATUSTEXT", mark) if "SET_ATTITUDE_TARGET" in m.text]) == 1, \
        "the refusal is said once, not once per message"
    mav.command_long_send(ts, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_OFFBOARD,
                          0, 0, 0, 0, 0)
    ack = rover.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_SET_MODE, 3.0, since=mark)
    assert ack.result == M.MAV_RESULT_DENIED, f"OFFBOARD on attitude setpoints only: result {ack.result}"
