"""The rover autopilot's MAVLink microservices, exercised by pymavlink over real UDP sockets."""
import math
import socket
import struct
import time

import pytest
from pymavlink import mavutil

from tests.conftest import start_stack
from tests.mavclient import Client

M = mavutil.mavlink
HOME = (39.6766, -104.9619)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = start_stack(str(tmp_path_factory.mktemp("rover")), speedup="4")
    yield s
    s.stop()


@pytest.fixture
def gcs(stack):
    c = Client(stack.gcs_url())
    c.wait_heartbeat()
    yield c
    c.close()


def offset_deg(north_m, east_m):
    return (HOME[0] + north_m / 111_000.0, HOME[1] + east_m / (111_000.0 * math.cos(math.radians(HOME[0]))))


def upload(gcs, items, mission_type=0, stop_after=None):
    """Mission upload handshake; returns the final MISSION_ACK type (or None if we stopped early)."""
    ts, tc = gcs.target
    gcs.drain()
    gcs.mav.mission_count_send(ts, tc, len(items), mission_type)
    sent = 0
    answered = set()
    while True:
        msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 3)
        assert msg is not None, "vehicle stopped answering the upload"
        if msg.get_type() == "MISSION_ACK":
            if sent > len(answered):
                # We were slow and the vehicle asked again (its 0.5 s retry): the repeated last item is acked
                # again. Take that ACK now, or the next exchange reads it as its own.
                gcs.recv("MISSION_ACK", 0.5)
            return msg.type
        if stop_after is not None and sent >= stop_after:
            return None
        assert (msg.target_system, msg.target_component) == (250, 190), "request not addressed to us"
        cmd, frame, p, (n, e, alt) = items[msg.seq]
        lat, lon = offset_deg(n, e)
        gcs.mav.mission_item_int_send(ts, tc, msg.seq, frame, cmd, int(msg.seq == 0), 1, *p,
                                      int(lat * 1e7), int(lon * 1e7), alt, mission_type)
        sent += 1
        answered.add(msg.seq)


def download(gcs, mission_type=0):
    ts, tc = gcs.target
    gcs.mav.mission_request_list_send(ts, tc, mission_type)
    count = gcs.recv("MISSION_COUNT", 3)
    assert count is not None
    items = []
    for seq in range(count.count):
        gcs.mav.mission_request_int_send(ts, tc, seq, mission_type)
        item = gcs.recv("MISSION_ITEM_INT", 3, lambda m: m.seq == seq)
        assert item is not None, f"item {seq} not sent"
        items.append(item)
    gcs.mav.mission_ack_send(ts, tc, M.MAV_MISSION_ACCEPTED, mission_type)
    return items


WP = M.MAV_CMD_NAV_WAYPOINT
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
SQUARE = [(WP, REL, (0, 1, 0, 0), (8, 0, 0)), (WP, REL, (2, 1, 0, 0), (8, 8, 0)),
          (WP, REL, (0, 1, 0, 0), (0, 8, 0))]


def test_heartbeat_identity_and_default_streams(gcs):
    hb = gcs.recv("HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1)
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_GROUND_ROVER
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    seen = {}
    deadline = time.monotonic() + 4
    while time.monotonic() < deadline:
        msg = gcs.recv(["SYS_STATUS", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
                        "ATTITUDE", "ATTITUDE_QUATERNION", "GPS_RAW_INT", "VFR_HUD", "BATTERY_STATUS",
                        "HOME_POSITION", "MISSION_CURRENT", "SYSTEM_TIME"], 1)
        if msg:
            seen[msg.get_type()] = msg
    assert len(seen) == 12, f"missing default streams: {set(seen) ^ set(seen)}"
    gps = seen["GPS_RAW_INT"]
    assert gps.fix_type == 3 and gps.satellites_visible >= 10
    status = seen["SYS_STATUS"]
    for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_PREARM_CHECK):
        assert status.onboard_control_sensors_present & bit
    pos = seen["GLOBAL_POSITION_INT"]
    assert abs(pos.lat * 1e-7 - HOME[0]) < 1e-4 and abs(pos.lon * 1e-7 - HOME[1]) < 1e-4


def test_autopilot_version_and_request_message(gcs):
    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    ver = gcs.recv("AUTOPILOT_VERSION", 2)
    for cap in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE):
        assert ver.capabilities & cap
    assert ver.flight_sw_version >= 0x01040100 and ver.uid != 0
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 64000).result == M.MAV_RESULT_UNSUPPORTED   # no such message
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION).result == M.MAV_RESULT_ACCEPTED
    assert gcs.recv("HOME_POSITION", 2) is not None


def test_set_message_interval_changes_rate(gcs):
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 50_000).result == \
        M.MAV_RESULT_ACCEPTED
    gcs.drain()
    boot = []
    while len(boot) < 12:
        msg = gcs.recv(["VFR_HUD", "ATTITUDE"], 3)
        assert msg is not None
        if msg.get_type() == "ATTITUDE":
            boot.append(msg.time_boot_ms)
    huds = 0
    gcs.drain()
    start = gcs.recv("ATTITUDE", 2).time_boot_ms
    while True:
        msg = gcs.recv(["VFR_HUD", "ATTITUDE"], 3)
        if msg.get_type() == "VFR_HUD":
            huds += 1
        elif msg.time_boot_ms - start >= 2000:
            break
    assert 30 <= huds <= 50, f"expected ~20 Hz VFR_HUD over 2 s of sim time, got {huds}"
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 0).result == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == M.MAV_RESULT_UNSUPPORTED


def test_every_command_gets_one_ack_unknown_is_unsupported(gcs):
    assert gcs.command(31999).result == M.MAV_RESULT_UNSUPPORTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 10).result == \
        M.MAV_RESULT_DENIED
    # Retries are idempotent: same command twice, same answer, one ACK each.
    for _ in range(2):
        assert gcs.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1).result == M.MAV_RESULT_ACCEPTED


def test_param_list_read_set_and_errors(gcs, stack):
    ts, tc = gcs.target
    gcs.mav.param_request_list_send(ts, tc)
    values = {}
    count = None
    deadline = time.monotonic() + 10
    while (count is None or len(values) < count) and time.monotonic() < deadline:
        msg = gcs.recv("PARAM_VALUE", 2)
        if msg is None:
            break
        count = msg.param_count
        if msg.param_id != "_HASH_CHECK":       # PX4's cache hash leads the list (test_qgc_parity.py)
            values[msg.param_id] = msg
    assert count is not None and len(values) == count >= 40
    assert {m.param_index for m in values.values()} == set(range(count))
    for name in ("MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "NAV_ACC_RAD", "MPC_XY_CRUISE", "FLW_TGT_HT",
                 "FLW_TGT_ALT_M", "SYS_AUTOSTART", "CAL_GYRO0_ID"):
        assert name in values, name
    autostart = values["SYS_AUTOSTART"]
    assert autostart.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", autostart.param_value))[0] != 0   # byte-wise encoding
    # Read by name and by index.
    gcs.mav.param_request_read_send(ts, tc, b"NAV_ACC_RAD", -1)
    by_name = gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "NAV_ACC_RAD")
    gcs.mav.param_request_read_send(ts, tc, b"", by_name.param_index)
    by_index = gcs.recv("PARAM_VALUE", 2, lambda m: m.param_index == by_name.param_index)
    assert by_index.param_id == "NAV_ACC_RAD"
    # Set: echoed with the stored type.
    gcs.mav.param_set_send(ts, tc, b"RTL_RETURN_ALT", 42.5, M.MAV_PARAM_TYPE_REAL32)
    echo = gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "RTL_RETURN_ALT")
    assert echo.param_value == 42.5 and echo.param_type == M.MAV_PARAM_TYPE_REAL32
    # Unknown name: PARAM_ERROR DOES_NOT_EXIST, at once.
    gcs.mav.param_request_read_send(ts, tc, b"NO_SUCH_PARAM", -1)
    err = gcs.recv("PARAM_ERROR", 2)
    assert err is not None and err.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST
    # Out of range: refused, and the stored value is re-sent unchanged.
    gcs.mav.param_set_send(ts, tc, b"NAV_ACC_RAD", -5.0, M.MAV_PARAM_TYPE_REAL32)
    err = gcs.recv("PARAM_ERROR", 2)
    assert err.error == M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    kept = gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "NAV_ACC_RAD")
    assert kept.param_value == by_name.param_value
    gcs.mav.param_set_send(ts, tc, b"RTL_RETURN_ALT", math.nan, M.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("PARAM_ERROR", 2).error == M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE


def test_mission_upload_download_roundtrip_and_fence_rally(gcs):
    assert upload(gcs, SQUARE) == M.MAV_MISSION_ACCEPTED
    items = download(gcs)
    assert len(items) == 3
    for item, (cmd, frame, p, (n, e, alt)) in zip(items, SQUARE):
        lat, lon = offset_deg(n, e)
        assert item.command == cmd and item.x == int(lat * 1e7) and item.y == int(lon * 1e7)
        assert item.param1 == p[0]
    fence = [(M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_FRAME_GLOBAL_INT, (4, 0, 0, 0), ne)
             for ne in ((-50, -50, 0), (-50, 50, 0), (50, 50, 0), (50, -50, 0))]
    rally = [(M.MAV_CMD_NAV_RALLY_POINT, REL, (0, 0, 0, 0), (5, 5, 0))]
    assert upload(gcs, fence, M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_ACCEPTED
    assert upload(gcs, rally, M.MAV_MISSION_TYPE_RALLY) == M.MAV_MISSION_ACCEPTED
    assert len(download(gcs, M.MAV_MISSION_TYPE_FENCE)) == 4
    assert len(download(gcs, M.MAV_MISSION_TYPE_RALLY)) == 1
    assert len(download(gcs)) == 3, "fence/rally uploads must not touch the mission"
    # Set current by message: answered with MISSION_CURRENT at once.
    gcs.mav.mission_set_current_send(*gcs.target, 2)
    assert gcs.recv("MISSION_CURRENT", 2, lambda m: m.seq == 2) is not None
    # Partial update of item 1.
    gcs.mav.mission_write_partial_list_send(*gcs.target, 1, 1, 0)
    req = gcs.recv("MISSION_REQUEST_INT", 2)
    assert req.seq == 1
    lat, lon = offset_deg(6, 6)
    gcs.mav.mission_item_int_send(*gcs.target, 1, REL, WP, 0, 1, 0, 1, 0, 0, int(lat * 1e7), int(lon * 1e7), 0, 0)
    assert gcs.recv("MISSION_ACK", 2).type == M.MAV_MISSION_ACCEPTED
    items = download(gcs)
    assert len(items) == 3 and items[1].x == int(lat * 1e7)
    # Clear.
    gcs.mav.mission_clear_all_send(*gcs.target, M.MAV_MISSION_TYPE_RALLY)
    assert gcs.recv("MISSION_ACK", 2).type == M.MAV_MISSION_ACCEPTED
    assert len(download(gcs, M.MAV_MISSION_TYPE_RALLY)) == 0


def test_bad_missions_are_refused_and_old_mission_kept(gcs):
    assert upload(gcs, SQUARE) == M.MAV_MISSION_ACCEPTED
    takeoff = [(M.MAV_CMD_NAV_TAKEOFF, REL, (0, 0, 0, 0), (0, 0, 10))] + SQUARE
    assert upload(gcs, takeoff) == M.MAV_MISSION_UNSUPPORTED
    # Impossible latitude (x beyond +-90 deg): INVALID_PARAM5_X.
    ts, tc = gcs.target
    gcs.drain()                     # nothing left over from the exchange before
    gcs.mav.mission_count_send(ts, tc, 1, 0)
    gcs.recv("MISSION_REQUEST_INT", 2)
    gcs.mav.mission_item_int_send(ts, tc, 0, REL, WP, 1, 1, 0, 0, 0, 0, 950_000_000, 0, 0, 0)
    assert gcs.recv("MISSION_ACK", 2).type == M.MAV_MISSION_INVALID_PARAM5_X
    gcs.drain()                     # nothing left over from the exchange before
    gcs.mav.mission_count_send(ts, tc, 1, 0)
    gcs.recv("MISSION_REQUEST_INT", 2)
    gcs.mav.mission_item_int_send(ts, tc, 0, REL, WP, 1, 1, 0, 0, 0, 0, int(HOME[0] * 1e7), 1_900_000_000, 0, 0)
    assert gcs.recv("MISSION_ACK", 2).type == M.MAV_MISSION_INVALID_PARAM6_Y
    # Too far from home (MIS_DIST_1WP): DENIED with a reason.
    far = [(WP, REL, (0, 1, 0, 0), (5000, 0, 0))]
    assert upload(gcs, far) == M.MAV_MISSION_DENIED
    # Unsupported frame.
    gcs.drain()                     # nothing left over from the exchange before
    gcs.mav.mission_count_send(ts, tc, 1, 0)
    gcs.recv("MISSION_REQUEST_INT", 2)
    gcs.mav.mission_item_int_send(ts, tc, 0, M.MAV_FRAME_LOCAL_NED, WP, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    assert gcs.recv("MISSION_ACK", 2).type == M.MAV_MISSION_UNSUPPORTED_FRAME
    # A client that vanishes mid-upload: the vehicle gives up, the old mission stays.
    assert upload(gcs, SQUARE + SQUARE, stop_after=2) is None
    assert len(download(gcs)) == 3, "a read while an upload is open must see the stored mission"
    ack = gcs.recv("MISSION_ACK", 8)
    assert ack is not None and ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    items = download(gcs)
    assert len(items) == 3, "stored mission lost after refused / abandoned uploads"


def test_malformed_frames_and_foreign_targets_are_ignored(gcs, stack):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle_port = 18570 + stack.offset
    garbage = [b"", b"\xfd", b"\xfd\x09\x00\x00\x00\xff\xbe\x00\x00", b"\xfe\x05" + b"\x00" * 3,
               bytes(range(256)), b"\xfd\xff" + b"\x00" * 300, b"\xfd\x09\x00\x00\x01\xff\xbe\x4c\x00\x00" + b"\xaa" * 20]
    for blob in garbage * 5:
        sock.sendto(blob, ("127.0.0.1", vehicle_port))
    # A command to another system and to another component must not be answered.
    gcs.mav.command_long_send(99, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    gcs.mav.command_long_send(gcs.target[0], 42, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert gcs.recv("COMMAND_ACK", 1.5) is None
    hb = gcs.recv("HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1)
    assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    # Still fully serviceable.
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == M.MAV_RESULT_ACCEPTED
    sock.close()


def test_set_mode_message_like_qgc(gcs):
    custom = (4 << 16) | (3 << 24)      # AUTO.LOITER
    gcs.mav.set_mode_send(gcs.target[0], M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (6 << 16))   # OFFBOARD: refused
    gcs.mav.set_mode_send(gcs.target[0], M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (1 << 16))   # MANUAL
    assert gcs.recv("HEARTBEAT", 3, lambda m: m.custom_mode == (1 << 16)) is not None
    gcs.mav.set_mode_send(gcs.target[0], M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom)
    assert gcs.recv("HEARTBEAT", 3, lambda m: m.custom_mode == custom) is not None


def test_arming_denied_without_gps_fix(gcs):
    ts, tc = gcs.target
    gcs.mav.param_set_send(ts, tc, b"SYS_FAILURE_EN", struct.unpack("<f", struct.pack("<i", 1))[0],
                           M.MAV_PARAM_TYPE_INT32)
    assert gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "SYS_FAILURE_EN") is not None
    assert gcs.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF).result == \
        M.MAV_RESULT_ACCEPTED
    try:
        assert gcs.recv("GPS_RAW_INT", 3, lambda m: m.fix_type < 3) is not None
        gcs.drain()
        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_DENIED
        text = gcs.recv("STATUSTEXT", 2, lambda m: "Arming denied" in m.text)
        assert text is not None and "GPS" in text.text
    finally:
        assert gcs.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OK).result == \
            M.MAV_RESULT_ACCEPTED
    gcs.wait_ready()


def test_mission_runs_to_completion_with_states(gcs):
    assert upload(gcs, SQUARE) == M.MAV_MISSION_ACCEPTED
    gcs.wait_ready()
    current = gcs.recv("MISSION_CURRENT", 3)
    assert current.mission_state == M.MISSION_STATE_NOT_STARTED and current.total == 3
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, 4, 4).result == M.MAV_RESULT_ACCEPTED
    assert gcs.recv("MISSION_CURRENT", 3, lambda m: m.mission_state == M.MISSION_STATE_ACTIVE) is not None
    reached = set()
    deadline = time.monotonic() + 30
    done = None
    while time.monotonic() < deadline and done is None:
        msg = gcs.recv(["MISSION_ITEM_REACHED", "MISSION_CURRENT"], 2)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ITEM_REACHED":
            reached.add(msg.seq)
        elif msg.mission_state == M.MISSION_STATE_COMPLETE:
            done = msg
    assert done is not None, "mission did not complete"
    assert reached == {0, 1, 2}
    pos = gcs.recv("LOCAL_POSITION_NED", 2)
    assert math.hypot(pos.x - 0, pos.y - 8) < 1.5, "rover not at the last waypoint"
    assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED
    home = gcs.recv("HOME_POSITION", 3)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        pos = gcs.recv("LOCAL_POSITION_NED", 2)
        if math.hypot(pos.x - home.x, pos.y - home.y) < 1.0 and math.hypot(pos.vx, pos.vy) < 0.05:
            break
    else:
        pytest.fail("RTL did not bring the rover home")
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
