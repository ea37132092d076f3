"""QGroundControl's mission and parameter transfers with its own timeouts and retries, over pymavlink.
The lossy-link tests and the loss bench use them to measure what a QGC user gets over a bad link.

The figures come from QGroundControl's source: PlanManager.h waits 1.5 s for an acknowledgement and
250 ms for an item it asked for, with 5 retries. During an upload it resends MISSION_COUNT until the
first request arrives. It fails when the vehicle stops asking for items for 1.5 s, and when the final
MISSION_ACK does not come; it never resends an item on its own. For parameters, ParameterManager
confirms a PARAM_SET by the PARAM_VALUE echo within 1 s and retries twice. It asks for the list up to
3 times, 5 s apart, and after the stream re-reads the missing indices ten at a time, up to 5 times each.
"""
import time

from pymavlink import mavutil

M = mavutil.mavlink
ACK_TIMEOUT_S = 1.5
ITEM_TIMEOUT_S = 0.25
MAX_RETRIES = 5
PARAM_ACK_TIMEOUT_S = 1.0
PARAM_SET_RETRIES = 2
PARAM_READ_RETRIES = 5
PARAM_READ_BATCH = 10
PARAM_STREAM_QUIET_S = 1.0
PARAM_LIST_TIMEOUT_S = 5.0
PARAM_LIST_TRIES = 3


class TransferFailed(Exception):
    """What QGroundControl would tell its user."""


def _next(client, types, until):
    left = until - time.monotonic()
    if left <= 0:
        return None
    msg = client.conn.recv_match(type=types, blocking=True, timeout=left)
    if msg is not None and msg.get_srcSystem() != client.target[0]:
        return _next(client, types, until)
    return msg


def upload(client, items, mission_type=0):
    """`items` as MISSION_ITEM_INT field tuples (command, frame, (p1..p4), (x, y, z)). Raises
    TransferFailed as QGroundControl fails; returns the number of MISSION_COUNTs sent."""
    ts, tc = client.target
    counts_sent, requested = 1, set()
    client.mav.mission_count_send(ts, tc, len(items), mission_type)
    until = time.monotonic() + ACK_TIMEOUT_S
    while True:
        msg = _next(client, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], until)
        if msg is None:
            if not requested:
                if counts_sent > MAX_RETRIES:
                    raise TransferFailed("Mission write mission count failed, maximum retries exceeded.")
                counts_sent += 1
                client.mav.mission_count_send(ts, tc, len(items), mission_type)
                until = time.monotonic() + ACK_TIMEOUT_S
                continue
            if len(requested) == len(items):
                raise TransferFailed("Mission write failed, vehicle failed to send final ack.")
            raise TransferFailed("Vehicle did not request all items from ground station")
        if getattr(msg, "mission_type", 0) != mission_type:
            continue
        if msg.get_type() == "MISSION_ACK":
            if msg.type != M.MAV_MISSION_ACCEPTED:
                raise TransferFailed(f"Vehicle returned error {msg.type}")
            if len(requested) < len(items):
                continue        # a late copy of an earlier transfer's ACK: QGC only logs it
            return counts_sent
        if not 0 <= msg.seq < len(items):
            raise TransferFailed(f"Vehicle requested item {msg.seq} out of range")
        command, frame, params, (x, y, z) = items[msg.seq]
        client.mav.mission_item_int_send(ts, tc, msg.seq, frame, command, int(msg.seq == 0), 1, *params,
                                         x, y, z, mission_type)
        requested.add(msg.seq)
        until = time.monotonic() + ACK_TIMEOUT_S


def download(client, mission_type=0):
    """The stored list as MISSION_ITEM_INT messages, or TransferFailed."""
    ts, tc = client.target
    count = None
    for _ in range(MAX_RETRIES + 1):
        client.mav.mission_request_list_send(ts, tc, mission_type)
        until = time.monotonic() + ACK_TIMEOUT_S
        while count is None:
            msg = _next(client, "MISSION_COUNT", until)
            if msg is None:
                break
            if getattr(msg, "mission_type", 0) == mission_type:
                count = msg.count
        if count is not None:
            break
    if count is None:
        raise TransferFailed("Mission request list failed, maximum retries exceeded.")
    items = []
    for seq in range(count):
        items.append(_download_item(client, seq, mission_type))
    client.mav.mission_ack_send(ts, tc, M.MAV_MISSION_ACCEPTED, mission_type)
    return items


def _download_item(client, seq, mission_type):
    ts, tc = client.target
    for _ in range(MAX_RETRIES + 1):
        client.mav.mission_request_int_send(ts, tc, seq, mission_type)
        until = time.monotonic() + ITEM_TIMEOUT_S
        while True:
            msg = _next(client, "MISSION_ITEM_INT", until)
            if msg is None:
                break
            if msg.seq == seq and getattr(msg, "mission_type", 0) == mission_type:
                return msg
    raise TransferFailed("Mission read failed, maximum retries exceeded.")


def param_set(client, name, value, kind=M.MAV_PARAM_TYPE_REAL32):
    """True once the vehicle echoes the value, False after QGC's retries ("Parameter write failed")."""
    ts, tc = client.target
    for _ in range(PARAM_SET_RETRIES + 1):
        client.mav.param_set_send(ts, tc, name.encode(), value, kind)
        until = time.monotonic() + PARAM_ACK_TIMEOUT_S
        while True:
            msg = _next(client, "PARAM_VALUE", until)
            if msg is None:
                break
            if msg.param_id == name and msg.param_value == value:
                return True
    return False


def param_list(client):
    """{name: value} of every parameter, read as QGC reads them: the list stream, then the gaps."""
    ts, tc = client.target
    values, total = {}, None
    for _ in range(PARAM_LIST_TRIES):
        client.mav.param_request_list_send(ts, tc)
        until = time.monotonic() + PARAM_LIST_TIMEOUT_S
        while total is None or len(values) < total:
            msg = _next(client, "PARAM_VALUE", until)
            if msg is None:
                break
            total = msg.param_count
            if msg.param_id != "_HASH_CHECK":   # PX4's cache hash leads the list; QGC handles it apart
                values[msg.param_index] = (msg.param_id, msg.param_value)
            until = time.monotonic() + PARAM_STREAM_QUIET_S
        if total is not None:
            break
    if total is None:
        raise TransferFailed("Vehicle did not respond to request for parameters")
    missing = [i for i in range(total) if i not in values]
    for _ in range(PARAM_READ_RETRIES + 1):
        for start in range(0, len(missing), PARAM_READ_BATCH):
            _read_batch(client, missing[start:start + PARAM_READ_BATCH], values)
        missing = [i for i in missing if i not in values]
        if not missing:
            return dict(values.values())
    raise TransferFailed(f"Parameters {missing} missing after {PARAM_READ_RETRIES} retries")


def _read_batch(client, indices, values):
    ts, tc = client.target
    for index in indices:
        client.mav.param_request_read_send(ts, tc, b"", index)
    wanted = set(indices)
    until = time.monotonic() + PARAM_ACK_TIMEOUT_S
    while wanted:
        msg = _next(client, "PARAM_VALUE", until)
        if msg is None:
            return
        values[msg.param_index] = (msg.param_id, msg.param_value)
        wanted.discard(msg.param_index)
