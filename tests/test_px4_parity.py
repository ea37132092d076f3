"""What QGroundControl and the MAVSDK examples do with a PX4 vehicle, and PX4 answers, over real MAVLink
with pymavlink as the client:

- QGC's takeoff button sends NAV_TAKEOFF while disarmed and arms only after the ACK: PX4 accepts it,
  switches to AUTO.TAKEOFF and takes off once armed;
- land() on a vehicle already on the ground is accepted (nothing to do);
- a mission's NAV_RETURN_TO_LAUNCH item hands over to Return mode: the vehicle reports AUTO.RTL, the
  mission is finished, and the vehicle comes home.
"""
import math
import struct

from pymavlink import mavutil

from tests.lossy_link import mission
from tests.mavclient import Client

M = mavutil.mavlink
AUTO, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL = 4, 2, 3, 4, 5
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED


def _mode(hb):
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def _client(stack):
    gcs = Client(stack.gcs_url())
    gcs.wait_heartbeat()
    gcs.mav.param_request_read_send(*gcs.target, b"SYS_AUTOSTART", -1)     # a client speaks: streams start
    gcs.wait_ready()
    return gcs


def _hover(gcs, alt_m):
    """Armed, took off to alt_m above home, holding; HOME_POSITION."""
    home = gcs.recv("HOME_POSITION", 3)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    ack = gcs.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, home.altitude / 1000 + alt_m)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert gcs.recv("HEARTBEAT", 40, lambda m: _mode(m) == (AUTO, SUB_LOITER)) is not None
    return home


def test_qgc_takeoff_button_and_land_on_the_ground(stack_factory):
    stack = stack_factory(vehicles=("heli",), speedup="max")
    gcs = _client(stack)
    try:
        assert gcs.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == \
            M.MAV_RESULT_ACCEPTED, "land() on the ground refused"
        home = gcs.recv("HOME_POSITION", 3)
        ack = gcs.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, home.altitude / 1000 + 5.0)
        assert ack.result == M.MAV_RESULT_ACCEPTED, f"takeoff while disarmed: {ack}"
        hb = gcs.recv("HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1 and _mode(m) == (AUTO, SUB_TAKEOFF))
        assert hb is not None and not hb.base_mode & ARMED, "not waiting in AUTO.TAKEOFF, disarmed"
        gcs.drain()
        assert abs(gcs.recv("GLOBAL_POSITION_INT", 3).relative_alt) < 300, "moved while disarmed"
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        top = gcs.recv("GLOBAL_POSITION_INT", 30, lambda m: m.relative_alt > 4500)
        assert top is not None, "armed in AUTO.TAKEOFF, it did not climb to the altitude asked"
        assert gcs.recv("HEARTBEAT", 20, lambda m: _mode(m) == (AUTO, SUB_LOITER)) is not None, \
            "no hold after the takeoff"
    finally:
        gcs.close()


def test_a_return_to_launch_mission_item_switches_to_return_mode(stack_factory):
    stack = stack_factory(vehicles=("rover",), speedup="max")
    gcs = _client(stack)
    try:
        items = mission(1, seed=0) + [(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_FRAME_MISSION, (0, 0, 0, 0), (0, 0, 0.0))]
        ts, tc = gcs.target
        gcs.mav.mission_count_send(ts, tc, len(items), 0)
        while True:
            msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 3)
            assert msg is not None
            if msg.get_type() == "MISSION_ACK":
                assert msg.type == M.MAV_MISSION_ACCEPTED
                break
            command, frame, params, (x, y, z) = items[msg.seq]
            gcs.mav.mission_item_int_send(ts, tc, msg.seq, frame, command, int(msg.seq == 0), 1, *params, x, y, z, 0)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, AUTO, SUB_MISSION).result == M.MAV_RESULT_ACCEPTED
        away = gcs.recv("LOCAL_POSITION_NED", 60, lambda m: m.x > 4.0)
        assert away is not None, "the rover never drove its waypoint"
        assert gcs.recv("HEARTBEAT", 60, lambda m: _mode(m) == (AUTO, SUB_RTL)) is not None, \
            "the RTL item did not switch to Return mode"
        done = gcs.recv("MISSION_CURRENT", 5, lambda m: m.mission_state == M.MISSION_STATE_COMPLETE)
        assert done is not None, "the mission is not finished once Return mode took over"
        home = gcs.recv("LOCAL_POSITION_NED", 60, lambda m: math.hypot(m.x, m.y) < 2.0)
        assert home is not None, "the rover did not come home"
    finally:
        gcs.close()


def test_pause_holds_at_the_braking_point(stack_factory):
    """QGC's pause (DO_REPOSITION with no position, change-mode flag) while the helicopter cruises: it
    stops ahead, where it can, and never turns back to where the pause was asked."""
    stack = stack_factory(vehicles=("heli",), speedup="4")
    gcs = _client(stack)
    try:
        home = _hover(gcs, 5.0)
        far_north_deg = home.latitude * 1e-7 + 60.0 / 111_000.0
        ack = gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, far_north_deg, home.longitude * 1e-7,
                          home.altitude / 1000 + 5.0)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        cruising = gcs.recv("LOCAL_POSITION_NED", 30, lambda m: m.vx > 3.0)
        assert cruising is not None, "never cruised north"
        ack = gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, math.nan, math.nan, math.nan)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        gcs.drain()
        paused_at = gcs.recv("LOCAL_POSITION_NED", 3)
        norths = [paused_at.x]
        while True:
            msg = gcs.recv("LOCAL_POSITION_NED", 3)
            norths.append(msg.x)
            if msg.time_boot_ms - paused_at.time_boot_ms > 10_000:
                break
        rest = norths[-1]
        assert rest - paused_at.x > 1.0, f"stopped {rest - paused_at.x:.1f} m past the pause: it turned back"
        assert max(norths) - rest < 0.7, f"overshot its hold point by {max(norths) - rest:.1f} m and came back"
        assert abs(msg.vx) < 0.3, "still moving 10 s after the pause"
    finally:
        gcs.close()


def _follow(gcs, target_lat_deg, target_lon_deg, sim_s):
    """FOLLOW_TARGET at 10 Hz (wall) from a target on the ground at 0 m AMSL (MAVSDK's follow-me example
    sends such altitudes); the relative altitudes the helicopter reported over `sim_s` simulated."""
    first, alts = None, []
    while True:
        gcs.mav.follow_target_send(0, 1, int(target_lat_deg * 1e7), int(target_lon_deg * 1e7), 0.0,
                                   [0.0] * 3, [0.0] * 3, [1, 0, 0, 0], [0.0] * 3, [0.0] * 3, 0)
        msg = gcs.recv("GLOBAL_POSITION_INT", 0.1)
        if msg is None:
            continue
        first = first or msg
        alts.append(msg.relative_alt / 1000.0)
        if msg.time_boot_ms - first.time_boot_ms > sim_s * 1000:
            return alts


def test_follow_me_keeps_its_height_over_a_target_on_the_ground(stack_factory):
    stack = stack_factory(vehicles=("heli",), speedup="4")
    gcs = _client(stack)
    try:
        for name, value in (("FLW_TGT_HT", 5.0), ("FLW_TGT_DST", 3.0)):
            gcs.mav.param_set_send(*gcs.target, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
            assert gcs.recv("PARAM_VALUE", 3, lambda m, n=name: m.param_id == n) is not None
        home = _hover(gcs, 5.0)
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, AUTO, 8).result == M.MAV_RESULT_ACCEPTED
        target = (home.latitude * 1e-7 + 6.0 / 111_000.0, home.longitude * 1e-7)
        alts = _follow(gcs, *target, sim_s=12.0)
        # FLW_TGT_ALT_M 0 (PX4's default): FLW_TGT_HT above home, whatever the target's altitude.
        assert min(alts) > 4.0 and abs(alts[-1] - 5.0) < 0.7, f"followed down to {min(alts):.1f} m"
        flw = struct.unpack("<f", struct.pack("<i", 2))[0]
        gcs.mav.param_set_send(*gcs.target, b"FLW_TGT_ALT_M", flw, M.MAV_PARAM_TYPE_INT32)
        assert gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == "FLW_TGT_ALT_M") is not None
        alts = _follow(gcs, *target, sim_s=12.0)
        # 2: the target's altitude (1,640 m below) - but never under the safety floor above home.
        assert min(alts) > 1.5 and abs(alts[-1] - 2.0) < 0.7, f"3D tracking went down to {min(alts):.1f} m"
    finally:
        gcs.close()


def test_orbit_mode_altitude_and_execution_status(stack_factory):
    """DO_ORBIT puts the helicopter in PX4's Orbit mode (POSCTL/ORBIT in the HEARTBEAT), at the altitude
    asked (param7, here 10 m above home from a 4 m hover), and ORBIT_EXECUTION_STATUS shows the circle."""
    stack = stack_factory(vehicles=("heli",), speedup="4")
    gcs = _client(stack)
    try:
        home = _hover(gcs, 4.0)
        centre = (home.latitude + int(8.0 / 111_000.0 * 1e7), home.longitude)
        gcs.mav.command_int_send(*gcs.target, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_ORBIT, 0, 0, 6.0, 2.0, 0,
                                 math.nan, *centre, home.altitude / 1000 + 10.0)
        ack = gcs.recv("COMMAND_ACK", 3, lambda m: m.command == M.MAV_CMD_DO_ORBIT)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
        assert gcs.recv("HEARTBEAT", 3, lambda m: _mode(m) == (3, 1)) is not None, "not in POSCTL/ORBIT"
        status = gcs.recv("ORBIT_EXECUTION_STATUS", 5)
        assert status is not None and status.radius == 6.0 and (status.x, status.y) == centre, status
        assert abs(status.z - (home.altitude / 1000 + 10.0)) < 0.1
        on_circle = gcs.recv("GLOBAL_POSITION_INT", 60, lambda m: abs(m.relative_alt - 10_000) < 500 and
                             abs(math.hypot((m.lat - centre[0]) * 0.0111, (m.lon - centre[1]) * 0.00855) - 6.0) < 1.0)
        assert on_circle is not None, "never on the 6 m circle at 10 m"
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, AUTO, SUB_LOITER).result == M.MAV_RESULT_ACCEPTED
        gcs.drain()
        assert gcs.recv("ORBIT_EXECUTION_STATUS", 2) is None, "the orbit status outlived the orbit"
    finally:
        gcs.close()
