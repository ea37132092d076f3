"""What QGroundControl and MAVSDK expect of a PX4 vehicle (issue 12), over real MAVLink on a running rover
stack: the parameter cache handshake (_HASH_CHECK), the parameters QGC's PX4 setup pages read, the
protocol queries (PROTOCOL_VERSION, standard modes, AUTOPILOT_VERSION's git hash) and the streams and
message intervals PX4 serves.
"""
import struct
import subprocess

import pytest
from pymavlink import mavutil
from pymavlink.generator.mavcrc import x25crc

from tests.conftest import ROOT, start_stack
from tests.mavclient import Client
from tests.mavsdk_driver import mavsdk_system, wait_until

M = mavutil.mavlink
HASH_INDEX = 65535
# QGC's PX4 plugin reads these by name (PX4's mavlink_parameters.cpp keeps the ones "QGC can't tolerate
# not finding"; the setup pages read the rest): name -> PX4's type.
I, F = M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32
QGC_REQUIRED = {
    "SYS_AUTOSTART": I, "SYS_AUTOCONFIG": I, "SYS_PARAM_VER": I, "COM_RC_IN_MODE": I,
    "RC_MAP_ROLL": I, "RC_MAP_PITCH": I, "RC_MAP_YAW": I, "RC_MAP_THROTTLE": I, "RC_MAP_FLTMODE": I,
    "RC_MAP_KILL_SW": I, "RC_MAP_RETURN_SW": I, "RC_MAP_OFFB_SW": I, "RC_CHAN_CNT": I,
    **{f"COM_FLTMODE{i}": I for i in range(1, 7)},
    "BAT1_SOURCE": I, "BAT1_N_CELLS": I, "BAT1_V_CHARGED": F, "BAT1_V_EMPTY": F, "BAT1_CAPACITY": F,
    "BAT_LOW_THR": F, "BAT_CRIT_THR": F, "BAT_EMERGEN_THR": F, "COM_LOW_BAT_ACT": I,
    "CAL_ACC0_ID": I, "CAL_GYRO0_ID": I, **{f"CAL_MAG{i}_ID": I for i in range(4)},
    **{f"CAL_MAG{i}_ROT": I for i in range(4)}, "SYS_HAS_MAG": I,
    "SENS_BOARD_ROT": I, "SENS_BOARD_X_OFF": F, "SENS_BOARD_Y_OFF": F, "SENS_BOARD_Z_OFF": F,
    "SENS_DPRES_OFF": F, "TRIG_MODE": I, "UAVCAN_ENABLE": I,
    "NAV_RCL_ACT": I, "COM_RC_LOSS_T": F, "NAV_DLL_ACT": I, "COM_DL_LOSS_T": F, "RTL_RETURN_ALT": F,
    "GF_ACTION": I, "GF_MAX_HOR_DIST": F, "GF_MAX_VER_DIST": F,
}


# --- QGC's cache hash, written from QGC's description (ParameterManager::_tryCacheHashLoad) ----------
def _crc_table():
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0xEDB88320 if c & 1 else c >> 1
        table.append(c)
    return table


CRC_TABLE = _crc_table()


def qgc_crc32(data, state):
    """QGC::crc32: the table-driven CRC-32 update, seeded by the caller, no final inversion."""
    for byte in data:
        state = CRC_TABLE[(state ^ byte) & 0xFF] ^ (state >> 8)
    return state


def qgc_cache_hash(cache):
    """Over the cache's names in QMap (sorted) order: each name's bytes, then its value's 4 bytes."""
    crc = 0
    for name in sorted(cache):
        crc = qgc_crc32(cache[name], qgc_crc32(name.encode(), crc))
    return crc


def raw_bytes(msg):
    """A PARAM_VALUE's value as the bytes QGC caches (byte-wise encoding: the float's own bytes)."""
    return struct.pack("<f", msg.param_value)


def protocol_version_payload(frame):
    """PROTOCOL_VERSION's 22 payload bytes from a MAVLink 2 frame, its CRC checked with the definition's
    CRC_EXTRA (217) as a receiver that knows the message checks it (trailing zeros restored)."""
    length = frame[1]
    crc = x25crc(frame[1:10 + length])
    crc.accumulate(bytes([217]))
    assert crc.crc == struct.unpack("<H", frame[10 + length:12 + length])[0], "PROTOCOL_VERSION fails its CRC"
    return frame[10:10 + length].ljust(22, b"\0")


def hash_of(msg):
    return struct.unpack("<I", raw_bytes(msg))[0]


# --- fixtures ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = start_stack(str(tmp_path_factory.mktemp("qgc")), speedup="2")
    yield s
    s.stop()


@pytest.fixture(scope="module")
def gcs(stack):
    """A GCS on the stack's UDP port that decodes the development dialect too (standard-mode messages)."""
    client = Client.__new__(Client)
    client.conn = mavutil.mavlink_connection(stack.gcs_url(), source_system=250, source_component=190,
                                             dialect="development")
    client.wait_heartbeat()
    client.wait_ready()
    yield client
    client.close()
    mavutil.set_dialect("common")


def request_list(gcs, quiet_s=1.0):
    """PARAM_REQUEST_LIST: (the _HASH_CHECK PARAM_VALUE, {name: PARAM_VALUE} of everything after it)."""
    gcs.drain()
    gcs.mav.param_request_list_send(*gcs.target)
    first = gcs.recv("PARAM_VALUE", 3)
    values = {}
    while (msg := gcs.recv("PARAM_VALUE", quiet_s)) is not None:
        values[msg.param_id] = msg
    return first, values


# --- the parameter cache ------------------------------------------------------------------------------
def test_hash_check_leads_the_list_matches_qgcs_crc_and_stops_the_stream(gcs):
    first, values = request_list(gcs)
    assert first is not None and first.param_id == "_HASH_CHECK", f"the list starts with {first}"
    assert first.param_index == HASH_INDEX and first.param_type == M.MAV_PARAM_TYPE_UINT32
    count = first.param_count
    assert len(values) == count and {m.param_index for m in values.values()} == set(range(count))
    cache = {name: raw_bytes(m) for name, m in values.items()}
    assert qgc_cache_hash(cache) == hash_of(first), "the vehicle's hash is not QGC's CRC of the list"

    # Reconnect with the cache: QGC checks the hash, answers PARAM_SET _HASH_CHECK, and the list stops.
    gcs.drain()
    gcs.mav.param_request_list_send(*gcs.target)
    again = gcs.recv("PARAM_VALUE", 3)
    assert again.param_id == "_HASH_CHECK" and qgc_cache_hash(cache) == hash_of(again)
    gcs.mav.param_set_send(*gcs.target, b"_HASH_CHECK", again.param_value, M.MAV_PARAM_TYPE_UINT32)
    streamed = []
    while (msg := gcs.recv("PARAM_VALUE", 1.0)) is not None:
        streamed.append(msg)
    assert len(streamed) < count // 2, f"{len(streamed)} of {count} parameters came after PARAM_SET _HASH_CHECK"

    # A changed value changes the hash: the stale cache no longer matches, the updated one does.
    gcs.mav.param_set_send(*gcs.target, b"RTL_RETURN_ALT", 41.5, M.MAV_PARAM_TYPE_REAL32)
    echo = gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == "RTL_RETURN_ALT")
    assert echo is not None and echo.param_value == 41.5
    gcs.mav.param_request_read_send(*gcs.target, b"_HASH_CHECK", -1)
    changed = gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == "_HASH_CHECK")
    assert hash_of(changed) != qgc_cache_hash(cache)
    assert hash_of(changed) == qgc_cache_hash({**cache, "RTL_RETURN_ALT": raw_bytes(echo)})
    gcs.mav.param_set_send(*gcs.target, b"RTL_RETURN_ALT", 30.0, M.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == "RTL_RETURN_ALT" and m.param_value == 30.0)


def test_every_parameter_qgcs_px4_pages_read_is_served_with_px4s_type(gcs):
    served = {}
    for name in QGC_REQUIRED:
        gcs.mav.param_request_read_send(*gcs.target, name.encode(), -1)
        served[name] = gcs.recv(["PARAM_VALUE", "PARAM_ERROR"], 2,
                                lambda m, name=name: m.param_id == name)
    missing = [n for n, m in served.items() if m is None or m.get_type() != "PARAM_VALUE"]
    assert not missing, f"QGC would say 'Parameters are missing from firmware': {missing}"
    wrong = {n: m.param_type for n, m in served.items() if m.param_type != QGC_REQUIRED[n]}
    assert not wrong, f"types differ from PX4's (QGC treats int and float differently): {wrong}"
    rc_mode = struct.unpack("<i", raw_bytes(served["COM_RC_IN_MODE"]))[0]
    assert rc_mode == 1, "COM_RC_IN_MODE must be 1 (MAVLink joystick only): there is no RC receiver"


# --- protocol queries -----------------------------------------------------------------------------------
def _command(gcs, command, *params):
    ack = gcs.command(command, *params)
    assert ack is not None, f"no COMMAND_ACK for {command}"
    return ack.result


def test_protocol_version_standard_modes_and_git_hash(gcs):
    gcs.drain()
    assert _command(gcs, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1) == M.MAV_RESULT_ACCEPTED
    reply = gcs.recv("UNKNOWN_300", 3)
    assert reply is not None, "no PROTOCOL_VERSION (300) after the ACK"
    version, lowest, highest = struct.unpack("<HHH", protocol_version_payload(bytes(reply.data))[:6])
    assert (version, lowest, highest) == (200, 100, 200)

    gcs.drain()
    assert _command(gcs, M.MAV_CMD_REQUEST_MESSAGE, 435, 0) == M.MAV_RESULT_ACCEPTED
    modes = []
    while (msg := gcs.recv("AVAILABLE_MODES", 1.0)) is not None:
        modes.append(msg)
    assert modes, "no AVAILABLE_MODES"
    count = modes[0].number_modes
    assert sorted(m.mode_index for m in modes) == list(range(1, count + 1))
    by_custom = {m.custom_mode: m for m in modes}
    mission = by_custom[(4 << 16) | (4 << 24)]             # PX4's AUTO.MISSION
    assert mission.standard_mode == 6, "AUTO.MISSION is the MISSION standard mode"
    assert by_custom[(4 << 16) | (5 << 24)].standard_mode == 5, "AUTO.RTL is SAFE_RECOVERY"
    hold = by_custom[(4 << 16) | (3 << 24)]
    assert hold.standard_mode == 0 and hold.mode_name == "Hold"
    assert _command(gcs, M.MAV_CMD_REQUEST_MESSAGE, 435, mission.mode_index) == M.MAV_RESULT_ACCEPTED
    one = gcs.recv("AVAILABLE_MODES", 2)
    assert one.mode_index == mission.mode_index and one.custom_mode == mission.custom_mode
    assert _command(gcs, M.MAV_CMD_REQUEST_MESSAGE, 435, count + 1) == M.MAV_RESULT_DENIED

    # CURRENT_MODE: streamed, and sent on a change.
    assert gcs.recv("CURRENT_MODE", 5) is not None, "CURRENT_MODE is not streamed"
    assert _command(gcs, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3) == M.MAV_RESULT_ACCEPTED
    now = gcs.recv("CURRENT_MODE", 3, lambda m: m.custom_mode == hold.custom_mode)
    assert now is not None and now.intended_custom_mode == hold.custom_mode
    assert _command(gcs, M.MAV_CMD_REQUEST_MESSAGE, 437) == M.MAV_RESULT_ACCEPTED
    assert gcs.recv("AVAILABLE_MODES_MONITOR", 2) is not None

    # AUTOPILOT_VERSION: the project's commit in flight_custom_version, printed as QGC prints it.
    assert _command(gcs, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    version = gcs.recv("AUTOPILOT_VERSION", 3)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    assert "".join(f"{b:02x}" for b in reversed(version.flight_custom_version)) == head[:16]


# --- streams and message intervals ------------------------------------------------------------------------
def test_px4_streams_and_intervals_up_to_the_control_rate(gcs):
    for kind in ("ALTITUDE", "ESTIMATOR_STATUS", "RC_CHANNELS", "VIBRATION"):
        assert gcs.recv(kind, 25) is not None, f"{kind} is not streamed"
    status = gcs.recv("ESTIMATOR_STATUS", 5)
    assert status.flags & M.ESTIMATOR_ATTITUDE and status.flags & M.ESTIMATOR_POS_HORIZ_ABS
    alt = gcs.recv("ALTITUDE", 5)
    assert abs(alt.altitude_relative) < 2.0, f"a rover on the ground, {alt.altitude_relative:.1f} m up"

    hz = M.MAVLINK_MSG_ID_HIGHRES_IMU
    assert _command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, hz, 1e6 / 100) == M.MAV_RESULT_DENIED
    assert _command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, hz, 1e6 / 50) == M.MAV_RESULT_ACCEPTED
    imu = []
    while len(imu) < 60 and (msg := gcs.recv("HIGHRES_IMU", 5)) is not None:
        imu.append(msg)
    span_s = (imu[-1].time_usec - imu[0].time_usec) * 1e-6
    assert len(imu) == 60 and abs((len(imu) - 1) / span_s - 50) < 5, f"{len(imu)} HIGHRES_IMU over {span_s:.2f} s"
    assert abs(imu[-1].zacc + 9.81) < 1.5, f"a level rover measures -g on z, not {imu[-1].zacc:.2f}"
    gcs.mav.command_long_send(*gcs.target, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, hz, 0, 0, 0, 0, 0, 0)
    interval = gcs.recv("MESSAGE_INTERVAL", 3, lambda m: m.message_id == hz)
    assert interval.interval_us == 20000
    assert _command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, hz, -1) == M.MAV_RESULT_ACCEPTED


def test_mavsdk_set_rates_are_accepted(stack):
    from mavsdk.plugins.telemetry import Telemetry
    with mavsdk_system(stack) as system:
        telemetry = Telemetry(system)
        for set_rate in (telemetry.set_rate_imu, telemetry.set_rate_altitude, telemetry.set_rate_rc_status,
                         telemetry.set_rate_position, telemetry.set_rate_attitude_euler):
            set_rate(50.0)           # raises TelemetryError unless the vehicle ACCEPTs
        # MAVSDK's imu() reads HIGHRES_IMU, which streams now because set_rate_imu asked for it.
        wait_until(lambda: abs(telemetry.imu().acceleration_frd.down_m_s2 + 9.81) < 1.5, 10,
                   lambda: f"MAVSDK's imu() is {telemetry.imu().acceleration_frd.down_m_s2} m/s^2 down, not -g")
