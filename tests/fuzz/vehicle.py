"""What a fuzz run checks on the live vehicle, by MAVLink only: it answers (HEARTBEAT, a parameter
read, a mission download), its parameters and mission (read back whole) against what was
acknowledged, and its processes' logs free of tracebacks and swallowed errors.
"""
import re
import struct

from .dialect import M

# A traceback, or an exception the autopilot caught and reported instead of dying (autopilot._serve,
# commands.handle): both are bugs the fuzzer found.
FAILURE_LINES = re.compile(r"Traceback|Error handling \w+|Command \d+ failed")


def failures_in(log_text):
    return [line for line in log_text.splitlines() if FAILURE_LINES.search(line)]


def raw(value):
    """A float as its bits: parameters compare exactly (and NaN equals NaN)."""
    return struct.pack("<f", value)


def read_params(client, timeout_s=10.0):
    """Every parameter by PARAM_REQUEST_LIST (missing indices read one by one): {name: bits}."""
    ts, tc = client.target
    client.drain()
    client.mav.param_request_list_send(ts, tc)
    values, count = {}, None
    for _ in range(3):
        while count is None or len(values) < count:
            msg = client.recv("PARAM_VALUE", 1.0 if values else timeout_s)
            if msg is None:
                break
            if msg.param_id == "_HASH_CHECK":       # the cache hash, not a parameter (as QGC reads it)
                continue
            count = msg.param_count
            values[msg.param_index] = (msg.param_id, raw(msg.param_value))
        if count is not None and len(values) >= count:
            break
        for index in range(count or 0):
            if index not in values:
                client.mav.param_request_read_send(ts, tc, b"", index)
    assert count is not None and len(values) == count, f"read {len(values)} of {count} parameters"
    return dict(values.values())


def read_param(client, name, timeout_s=3.0):
    ts, tc = client.target
    client.mav.param_request_read_send(ts, tc, name.encode(), -1)
    msg = client.recv("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)
    return None if msg is None else raw(msg.param_value)


def _item_key(item):
    """What a stored item is (its `current` flag left out: MISSION_SET_CURRENT may move it)."""
    return (item.seq, item.frame, item.command, item.autocontinue, *map(raw, (item.param1, item.param2,
            item.param3, item.param4)), item.x, item.y, raw(item.z), item.mission_type)


def download_mission(client, mission_type=0, timeout_s=3.0):
    """The stored list, item by item (MISSION_REQUEST_INT), as comparable tuples; None if it fails."""
    ts, tc = client.target
    client.drain()
    client.mav.mission_request_list_send(ts, tc, mission_type)
    count = client.recv("MISSION_COUNT", timeout_s, lambda m: m.mission_type == mission_type)
    if count is None:
        return None
    items = []
    for seq in range(count.count):
        for _ in range(3):
            client.mav.mission_request_int_send(ts, tc, seq, mission_type)
            item = client.recv("MISSION_ITEM_INT", 1.0, lambda m, s=seq: m.seq == s)
            if item is not None:
                items.append(_item_key(item))
                break
        else:
            return None
    client.mav.mission_ack_send(ts, tc, M.MAV_MISSION_ACCEPTED, mission_type)
    return items


def upload_mission(client, items, mission_type=0, timeout_s=2.0):
    """MISSION_COUNT, then each item the vehicle asks for; the final MISSION_ACK's result (None: none)."""
    ts, tc = client.target
    client.drain()
    client.mav.mission_count_send(ts, tc, len(items), mission_type)
    while True:
        msg = client.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout_s)
        if msg is None or msg.get_type() == "MISSION_ACK":
            return None if msg is None else msg.type
        if 0 <= msg.seq < len(items):
            item = items[msg.seq]
            item.seq, item.target_system, item.target_component, item.mission_type = msg.seq, ts, tc, mission_type
            client.mav.send(item)


def baseline_mission(lat_deg, lon_deg):
    """Three waypoints beside home: what the vehicle holds before a run."""
    return [M.MAVLink_mission_item_int_message(0, 0, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                                               0, 1, 0, 1.0, 0, 0, round((lat_deg + 1e-4 * seq) * 1e7),
                                               round(lon_deg * 1e7), 10.0, 0) for seq in range(3)]


def answers(client):
    """The vehicle answers a HEARTBEAT, a parameter read and a mission download: [problems]."""
    problems = []
    client.drain()
    if client.recv("HEARTBEAT", 3, lambda m: m.get_srcSystem() == client.target[0]) is None:
        problems.append("no HEARTBEAT")
    if read_param(client, "MIS_TAKEOFF_ALT") is None:
        problems.append("no PARAM_VALUE for a PARAM_REQUEST_READ")
    if download_mission(client) is None:
        problems.append("mission download failed")
    return problems
