"""One vehicle as the GCS sees it: live state from its telemetry, and the requests a GCS makes
(commands with retries, modes, arming, mission upload and download). Standard MAVLink only, so it
works against any PX4-personality vehicle.
"""
import math
import time
from collections import deque
from dataclasses import dataclass, field

from pymavlink import mavutil

M = mavutil.mavlink
PX4_MODES = {"MANUAL": (1, 0), "POSCTL": (3, 0), "POSCTL.ORBIT": (3, 1), "AUTO.TAKEOFF": (4, 2), "AUTO.LOITER": (4, 3),
             "AUTO.MISSION": (4, 4), "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6), "AUTO.FOLLOW_TARGET": (4, 8),
             "AUTO.PRECLAND": (4, 9), "OFFBOARD": (6, 0)}
COMMAND_TIMEOUT_S = 0.5
COMMAND_RETRIES = 3
MISSION_TIMEOUT_S = 1.0
MISSION_RETRIES = 5


class CommandError(RuntimeError):
    pass


class MissionError(RuntimeError):
    pass


def mode_name(custom_mode):
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    for name, (m, s) in PX4_MODES.items():
        if m == main and (s == sub or m != 4):
            return name
    return f"UNKNOWN({main}.{sub})"


@dataclass
class VehicleState:
    mode: str = "?"
    armed: bool = False
    mav_type: int = 0
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan
    relative_alt_m: float = math.nan
    vel_ned: tuple = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    local_ned: tuple = (math.nan, math.nan, math.nan)
    home: tuple | None = None          # (lat, lon, alt)
    battery_remaining: float = math.nan
    landed_state: int = 0
    mission_seq: int = 0
    mission_total: int = 0
    mission_state: int = 0
    reached: list = field(default_factory=list)
    statustexts: deque = field(default_factory=lambda: deque(maxlen=200))
    sim_time_s: float = 0.0
    last_heard_wall: float = 0.0
    sensors_health: int = 0


class Vehicle:
    def __init__(self, connection, sysid):
        self.conn = connection
        self.sysid = sysid
        self.state = VehicleState()
        self.acks = {}              # command id -> last COMMAND_ACK
        self.mission_inbox = deque(maxlen=2000)
        self.params = {}            # name -> last PARAM_VALUE value (REAL32 view)

    # --- telemetry ----------------------------------------------------------------------------
    def handle(self, msg):
        s = self.state
        s.last_heard_wall = time.monotonic()
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            s.mode = mode_name(msg.custom_mode)
            s.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            s.mav_type = msg.type
        elif kind == "GLOBAL_POSITION_INT":
            s.lat_deg, s.lon_deg, s.alt_m = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
            s.relative_alt_m = msg.relative_alt * 1e-3
            s.vel_ned = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
            s.heading_deg = msg.hdg / 100.0 if msg.hdg != 65535 else s.heading_deg
            s.sim_time_s = msg.time_boot_ms / 1000.0
        elif kind == "LOCAL_POSITION_NED":
            s.local_ned = (msg.x, msg.y, msg.z)
        elif kind == "HOME_POSITION":
            s.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        elif kind == "SYS_STATUS":
            s.sensors_health = msg.onboard_control_sensors_health
            if msg.battery_remaining >= 0:
                s.battery_remaining = msg.battery_remaining / 100.0
        elif kind == "BATTERY_STATUS" and msg.battery_remaining >= 0:
            s.battery_remaining = msg.battery_remaining / 100.0
        elif kind == "EXTENDED_SYS_STATE":
            s.landed_state = msg.landed_state
        elif kind == "MISSION_CURRENT":
            s.mission_seq, s.mission_total, s.mission_state = msg.seq, msg.total, msg.mission_state
        elif kind == "MISSION_ITEM_REACHED":
            s.reached.append(msg.seq)
        elif kind == "STATUSTEXT":
            s.statustexts.append(msg.text)
        elif kind == "COMMAND_ACK":
            self.acks[msg.command] = msg
        elif kind == "PARAM_VALUE":
            self.params[msg.param_id] = msg.param_value
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM_INT"):
            self.mission_inbox.append(msg)

    @property
    def ready_to_arm(self):
        return bool(self.state.sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)

    def wait(self, predicate, timeout, what):
        """Block until predicate(state) holds; TimeoutError naming `what` otherwise."""
        deadline = time.monotonic() + timeout
        with self.conn.changed:
            while not predicate(self.state):
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"vehicle {self.sysid}: {what} not seen within {timeout:.0f} s")
                self.conn.changed.wait(left)

    # --- commands -----------------------------------------------------------------------------
    def command(self, command, *params, retries=COMMAND_RETRIES, timeout=COMMAND_TIMEOUT_S):
        """COMMAND_LONG with retries; returns MAV_RESULT. Raises CommandError if never acknowledged."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries + 1):
            with self.conn.lock:
                self.acks.pop(command, None)
            self.conn.send(self.conn.mav.command_long_encode(self.sysid, 1, command, attempt, *p), self.sysid)
            deadline = time.monotonic() + timeout
            with self.conn.changed:
                while command not in self.acks and time.monotonic() < deadline:
                    self.conn.changed.wait(deadline - time.monotonic())
                ack = self.acks.get(command)
            if ack is not None:
                return ack.result
        raise CommandError(f"vehicle {self.sysid}: command {command} not acknowledged after {retries + 1} tries")

    def require(self, command, *params, what=None):
        result = self.command(command, *params)
        if result != M.MAV_RESULT_ACCEPTED:
            reason = self.state.statustexts[-1] if self.state.statustexts else ""
            name = M.enums["MAV_RESULT"][result].name if result in M.enums["MAV_RESULT"] else result
            raise CommandError(f"vehicle {self.sysid}: {what or command} refused ({name}) {reason}".strip())

    def set_mode(self, name):
        main, sub = PX4_MODES[name]
        self.require(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                     main, sub, what=f"mode {name}")
        self.wait(lambda s: s.mode == name, 5, f"mode {name}")

    def arm(self):
        self.require(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm")
        self.wait(lambda s: s.armed, 5, "armed state")

    def disarm(self):
        self.require(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, what="disarm")
        self.wait(lambda s: not s.armed, 5, "disarmed state")

    def set_param(self, name, value, timeout=COMMAND_TIMEOUT_S, retries=COMMAND_RETRIES):
        """PARAM_SET (REAL32) until the vehicle echoes the value; raises CommandError otherwise."""
        for _ in range(retries + 1):
            with self.conn.lock:
                self.params.pop(name, None)
            self.conn.send(self.conn.mav.param_set_encode(self.sysid, 1, name.encode(), float(value),
                                                          M.MAV_PARAM_TYPE_REAL32), self.sysid)
            deadline = time.monotonic() + timeout
            with self.conn.changed:
                while name not in self.params and time.monotonic() < deadline:
                    self.conn.changed.wait(deadline - time.monotonic())
                echoed = self.params.get(name)
            if echoed is not None and abs(echoed - value) < 1e-4 * max(1.0, abs(value)):
                return
        raise CommandError(f"vehicle {self.sysid}: parameter {name} not set to {value}")

    # --- mission protocol ----------------------------------------------------------------------------
    def _next_mission_message(self, types, timeout):
        deadline = time.monotonic() + timeout
        with self.conn.changed:
            while True:
                while self.mission_inbox:
                    msg = self.mission_inbox.popleft()
                    if msg.get_type() in types:
                        return msg
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.conn.changed.wait(left)

    def upload_mission(self, items, mission_type=M.MAV_MISSION_TYPE_MISSION):
        """items: MISSION_ITEM_INT field tuples (frame, command, autocontinue, p1..p4, x, y, z).
        Raises MissionError with the vehicle's MAV_MISSION_RESULT on refusal."""
        with self.conn.lock:
            self.mission_inbox.clear()
        count_msg = self.conn.mav.mission_count_encode(self.sysid, 1, len(items), mission_type)
        self.conn.send(count_msg, self.sysid)
        retries = 0
        while True:
            msg = self._next_mission_message(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                                             MISSION_TIMEOUT_S)
            if msg is None:
                retries += 1
                if retries > MISSION_RETRIES:
                    raise MissionError(f"vehicle {self.sysid}: mission upload timed out")
                self.conn.send(count_msg, self.sysid)
                continue
            if getattr(msg, "mission_type", 0) != mission_type:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type != M.MAV_MISSION_ACCEPTED:
                    name = M.enums["MAV_MISSION_RESULT"][msg.type].name
                    raise MissionError(f"vehicle {self.sysid}: mission refused: {name}")
                return
            if not 0 <= msg.seq < len(items):
                continue
            frame, command, autocontinue, p1, p2, p3, p4, x, y, z = items[msg.seq]
            self.conn.send(self.conn.mav.mission_item_int_encode(
                self.sysid, 1, msg.seq, frame, command, int(msg.seq == 0), autocontinue, p1, p2, p3, p4,
                x, y, z, mission_type), self.sysid)

    def download_mission(self, mission_type=M.MAV_MISSION_TYPE_MISSION):
        with self.conn.lock:
            self.mission_inbox.clear()
        self.conn.send(self.conn.mav.mission_request_list_encode(self.sysid, 1, mission_type), self.sysid)
        count = self._next_mission_message(("MISSION_COUNT",), 2.0)
        if count is None:
            raise MissionError(f"vehicle {self.sysid}: no MISSION_COUNT")
        items = []
        for seq in range(count.count):
            for _ in range(MISSION_RETRIES):
                self.conn.send(self.conn.mav.mission_request_int_encode(self.sysid, 1, seq, mission_type), self.sysid)
                item = self._next_mission_message(("MISSION_ITEM_INT",), MISSION_TIMEOUT_S)
                if item is not None and item.seq == seq:
                    items.append(item)
                    break
            else:
                raise MissionError(f"vehicle {self.sysid}: item {seq} not received")
        self.conn.send(self.conn.mav.mission_ack_encode(self.sysid, 1, M.MAV_MISSION_ACCEPTED, mission_type), self.sysid)
        return items
