"""Mission microservice: upload, download, clear, set current, partial update, for the mission,
fence and rally types (MAVLink mission protocol; reference mavlink-clients.md section 6).

A transfer builds a new list aside and swaps it in only when the last item is accepted, so a
refused item or a client that vanishes mid-upload leaves the stored mission as it was.
"""
import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

MAX_ITEMS = 1000
# Wall clock, as the GCS runs on it; PX4's figures. The vehicle re-asks for a missing item well within
# the GCS's own wait for a request (QGroundControl gives up after 1.5 s without one), and gives up
# itself after a silence longer than a GCS's retry cycle for one item (MAVSDK: 6 x 0.5 s).
TRANSFER_REREQUEST_S = 0.25
TRANSFER_GIVE_UP_S = 5.0
ACK_REPEAT_AFTER_S = 0.15       # over a lossy link the final MISSION_ACK goes out once more (QGC never re-asks)
GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                 mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
TYPE_NAMES = {mavlink.MAV_MISSION_TYPE_MISSION: "mission", mavlink.MAV_MISSION_TYPE_FENCE: "fence",
              mavlink.MAV_MISSION_TYPE_RALLY: "rally"}


@dataclass(frozen=True)
class MissionItem:
    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int           # degE7 for global frames
    y: int
    z: float         # m
    mission_type: int = 0

    @property
    def lat_deg(self):
        return self.x * 1e-7

    @property
    def lon_deg(self):
        return self.y * 1e-7

    @property
    def is_global(self):
        return self.frame in GLOBAL_FRAMES

    @property
    def relative_alt(self):
        return self.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)

    @classmethod
    def from_message(cls, msg):
        if msg.get_type() == "MISSION_ITEM_INT":
            x, y = msg.x, msg.y
        else:   # legacy float MISSION_ITEM
            scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1.0
            x = _to_int(msg.x * scale) if math.isfinite(msg.x) else 2**31 - 1
            y = _to_int(msg.y * scale) if math.isfinite(msg.y) else 2**31 - 1
        return cls(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                   msg.param2, msg.param3, msg.param4, x, y, msg.z, getattr(msg, "mission_type", 0))

    def to_int_message(self, target):
        return mavlink.MAVLink_mission_item_int_message(
            *target, self.seq, self.frame, self.command, self.current, self.autocontinue, self.param1,
            self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type)

    def to_float_message(self, target):
        scale = 1e-7 if self.is_global else 1.0
        return mavlink.MAVLink_mission_item_message(
            *target, self.seq, self.frame, self.command, self.current, self.autocontinue, self.param1,
            self.param2, self.param3, self.param4, self.x * scale, self.y * scale, self.z, self.mission_type)


def _to_int(v):
    return max(-2**31, min(2**31 - 1, int(round(v))))


def check_coordinates(item: MissionItem):
    """MAV_MISSION_RESULT for an item whose global position cannot exist, else None."""
    if not item.is_global:
        return None
    if not -900_000_000 <= item.x <= 900_000_000:
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    if not -1_800_000_000 <= item.y <= 1_800_000_000:
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    if not math.isfinite(item.z) or not -1000.0 <= item.z <= 10000.0:
        return mavlink.MAV_MISSION_INVALID_PARAM7
    return None


@dataclass
class _Transfer:
    partner: tuple          # (sysid, compid)
    link: object
    mission_type: int
    first: int              # first seq requested (partial updates start later)
    last: int               # last seq requested
    expected: int
    items: list
    use_int: bool = True
    last_heard: float = 0.0         # wall time of the partner's last item
    last_request: float = 0.0       # wall time of our last MISSION_REQUEST


class MissionService:
    """`validate_item(item) -> MAV_MISSION_RESULT | None` and `validate_plan(type, items) ->
    (MAV_MISSION_RESULT, reason) | None` are the vehicle's rules; `on_changed(type)` is told of a new
    stored list; `on_set_current(seq) -> bool` asks the navigator to jump."""

    def __init__(self, clock, validate_item, validate_plan, on_changed, on_set_current, current_message,
                 statustext):
        self.lists = {t: [] for t in TYPE_NAMES}
        self.clock = clock
        self.validate_item = validate_item
        self.validate_plan = validate_plan
        self.on_changed = on_changed
        self.on_set_current = on_set_current
        self.current_message = current_message
        self.statustext = statustext
        self.transfer: _Transfer | None = None
        self.last_done = None   # (partner, type, last seq) of the last finished upload, for late retries
        self.ack_repeat = None  # (partner, peer, MISSION_ACK, wall time due) of the last finished upload

    @property
    def busy(self):
        """Something waits on the wall clock: a transfer, or the repeat of its final ACK."""
        return self.transfer is not None or self.ack_repeat is not None

    # --- dispatch ----------------------------------------------------------------------------
    def handle(self, msg, link, reply):
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_WRITE_PARTIAL_LIST": self._on_partial,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_SET_CURRENT": self._on_set_current,
            "MISSION_ACK": lambda m, l, r: None,     # end of a download; nothing to do
        }.get(msg.get_type())
        if self.ack_repeat is not None and self.ack_repeat[0] == self._partner(msg):
            self.ack_repeat = None          # the client has moved on: a late ACK would only confuse it
        if handler:
            handler(msg, link, reply)

    @staticmethod
    def _partner(msg):
        return (msg.get_srcSystem(), msg.get_srcComponent())

    def _ack(self, reply, msg, result, mission_type):
        reply(mavlink.MAVLink_mission_ack_message(*self._partner(msg), result, mission_type))

    def _valid_type(self, msg, reply):
        mission_type = getattr(msg, "mission_type", 0)
        if mission_type not in self.lists:
            self._ack(reply, msg, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return None
        return mission_type

    # --- upload ------------------------------------------------------------------------------
    def _busy_with_other(self, msg, reply, mission_type):
        t = self.transfer
        if t is not None and t.partner != self._partner(msg):
            self._ack(reply, msg, mavlink.MAV_MISSION_DENIED, mission_type)
            self.statustext("Mission upload refused: another transfer is in progress", 4)
            return True
        return False

    def _on_count(self, msg, link, reply):
        mission_type = self._valid_type(msg, reply)
        if mission_type is None or self._busy_with_other(msg, reply, mission_type):
            return
        if msg.count > MAX_ITEMS:
            self._ack(reply, msg, mavlink.MAV_MISSION_NO_SPACE, mission_type)
            self.statustext(f"Mission refused: {msg.count} items, at most {MAX_ITEMS}", 3)
            return
        self.transfer = None
        if msg.count == 0:
            self._commit(msg, link, reply, mission_type, [])
            return
        self._start(msg, link, reply, mission_type, 0, msg.count - 1)

    def _on_partial(self, msg, link, reply):
        mission_type = self._valid_type(msg, reply)
        if mission_type is None or self._busy_with_other(msg, reply, mission_type):
            return
        stored = self.lists[mission_type]
        start, end = msg.start_index, msg.end_index
        if end < 0:
            end = len(stored) - 1
        if not 0 <= start <= end < len(stored):
            self._ack(reply, msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        self._start(msg, link, reply, mission_type, start, end)

    def _start(self, msg, link, reply, mission_type, first, last):
        now = self.clock.wall()
        self.transfer = _Transfer(self._partner(msg), link, mission_type, first, last, first, [],
                                  last_heard=now)
        self._request_next(reply)

    def _request_next(self, reply):
        t = self.transfer
        t.last_request = self.clock.wall()
        cls = mavlink.MAVLink_mission_request_int_message if t.use_int else mavlink.MAVLink_mission_request_message
        reply(cls(*t.partner, t.expected, t.mission_type))

    def _on_item(self, msg, link, reply):
        mission_type = getattr(msg, "mission_type", 0)
        t = self.transfer
        if t is None or t.partner != self._partner(msg) or t.mission_type != mission_type:
            # A retry of the final item after our ACK was lost: confirm again.
            if self.last_done == (self._partner(msg), mission_type, msg.seq):
                self._ack(reply, msg, mavlink.MAV_MISSION_ACCEPTED, mission_type)
            return
        now = t.last_heard = self.clock.wall()
        if msg.seq != t.expected:
            # Ahead, or a copy of one we have (the GCS retried, or our request went out twice): ask
            # again for the one we need, but not for every copy of a burst.
            if msg.seq > t.expected or now - t.last_request >= TRANSFER_REREQUEST_S / 2:
                self._request_next(reply)
            return
        item = MissionItem.from_message(msg)
        item = replace(item, mission_type=mission_type)
        result = check_coordinates(item) or self.validate_item(item)
        if result is not None:
            self.transfer = None
            self._ack(reply, msg, result, mission_type)
            self.statustext(f"Mission item {msg.seq} refused ({_result_name(result)}); "
                            "stored mission unchanged", 3)
            return
        t.items.append(item)
        if msg.seq < t.last:
            t.expected += 1
            self._request_next(reply)
            return
        self.transfer = None
        if t.first == 0 and t.last + 1 == len(t.items):
            new_list = t.items
        else:
            new_list = list(self.lists[mission_type])
            new_list[t.first:t.last + 1] = t.items
        self._commit(msg, link, reply, mission_type, new_list)

    def _commit(self, msg, link, reply, mission_type, items):
        problem = self.validate_plan(mission_type, items) if items else None
        if problem is not None:
            result, reason = problem
            self._ack(reply, msg, result, mission_type)
            self.statustext(f"Mission refused: {reason}; stored mission unchanged", 3)
            return
        self.lists[mission_type] = [replace(it, seq=i) for i, it in enumerate(items)]
        self.last_done = (self._partner(msg), mission_type, len(items) - 1)
        self.on_changed(mission_type)       # stored (and persisted) before the ACK says so
        ack = mavlink.MAVLink_mission_ack_message(*self._partner(msg), mavlink.MAV_MISSION_ACCEPTED,
                                                  mission_type)
        reply(ack)
        self.ack_repeat = (self._partner(msg), link, ack, self.clock.wall() + ACK_REPEAT_AFTER_S)

    def tick(self):
        """Re-request a lost item, give up on a vanished client (old list kept), repeat a final ACK."""
        now = self.clock.wall()
        if self.ack_repeat is not None and now >= self.ack_repeat[3]:
            _, peer, ack, _ = self.ack_repeat
            self.ack_repeat = None
            peer.send_if_lossy(ack)
        t = self.transfer
        if t is None:
            return
        if now - t.last_heard > TRANSFER_GIVE_UP_S:
            self.transfer = None
            self.statustext(f"{TYPE_NAMES[t.mission_type].capitalize()} upload timed out; "
                            "stored list unchanged", 4)
            t.link.send(mavlink.MAVLink_mission_ack_message(
                *t.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED, t.mission_type))
        elif now - t.last_request >= TRANSFER_REREQUEST_S:
            self._request_next(t.link.send_important)

    # --- download, clear, current ----------------------------------------------------------------
    def _on_request_list(self, msg, link, reply):
        mission_type = self._valid_type(msg, reply)
        if mission_type is not None:
            reply(mavlink.MAVLink_mission_count_message(*self._partner(msg), len(self.lists[mission_type]),
                                                        mission_type))

    def _on_request(self, msg, link, reply):
        # Served even while this client's upload is open: the upload builds aside, so a read sees the
        # stored list (a client that gave up on an upload reads back at once, maybe over another link).
        mission_type = getattr(msg, "mission_type", 0)
        if mission_type not in self.lists:
            self._ack(reply, msg, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        items = self.lists[mission_type]
        if not 0 <= msg.seq < len(items):
            self._ack(reply, msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        item = items[msg.seq]
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            item = replace(item, current=int(msg.seq == self.current_seq()))
        target = self._partner(msg)
        reply(item.to_int_message(target) if msg.get_type() == "MISSION_REQUEST_INT"
              else item.to_float_message(target))

    def current_seq(self):
        return self.current_message().seq

    def _on_clear(self, msg, link, reply):
        mission_type = getattr(msg, "mission_type", 0)
        types = list(self.lists) if mission_type == mavlink.MAV_MISSION_TYPE_ALL else [mission_type]
        if any(t not in self.lists for t in types):
            self._ack(reply, msg, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        if self.transfer is not None and self.transfer.mission_type in types:
            self.transfer = None
        for t in types:
            self.lists[t] = []
            self.on_changed(t)
        self._ack(reply, msg, mavlink.MAV_MISSION_ACCEPTED, mission_type)

    def _on_set_current(self, msg, link, reply):
        if not self.on_set_current(msg.seq):
            self.statustext(f"Set current refused: no mission item {msg.seq}", 4)
        reply(self.current_message())

    @property
    def mission(self):
        return self.lists[mavlink.MAV_MISSION_TYPE_MISSION]


def _result_name(code):
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry else str(code)
