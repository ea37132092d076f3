"""Parameter table, persistence, and the MAVLink parameter protocol (byte-wise encoding, PX4 style).

A vehicle's table is data: a list of `Param` definitions, the common ones below plus the vehicle's
own. Values persist to a JSON file (only those that differ from the default), written atomically, so
a restart keeps them and a crash mid-write cannot lose them.
"""
import json
import math
import os
import struct
import time
import zlib
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class Param:
    name: str
    default: float
    kind: int = REAL32          # REAL32 or INT32
    min: float = -math.inf
    max: float = math.inf
    doc: str = ""


def fparam(name, default, lo=-math.inf, hi=math.inf, doc=""):
    return Param(name, float(default), REAL32, lo, hi, doc)


def iparam(name, default, lo=-2**31, hi=2**31 - 1, doc=""):
    return Param(name, int(default), INT32, lo, hi, doc)


# What QGroundControl's PX4 setup pages and its PX4 plugin read by name (a missing one pops "Parameters
# are missing from firmware"): PX4's names, types, ranges and defaults. Those marked "(setup page)" are
# served for QGC and change nothing here: there is no RC receiver, sensor calibration or trigger.
_SETUP = " (setup page: not used by this autopilot)"
QGC_SETUP_PARAMS = [
    iparam("COM_RC_IN_MODE", 1, 0, 4, "manual control input: 0 RC, 1 MAVLink joystick only (no RC needed), "
           "2 RC and joystick with fallback, 3 RC or joystick (first kept), 4 none"),
    *(iparam(f"RC_MAP_{axis}", 0, 0, 18, f"RC channel of {axis.lower()}, 0 = unassigned" + _SETUP)
      for axis in ("ROLL", "PITCH", "YAW", "THROTTLE", "FLTMODE", "KILL_SW", "RETURN_SW", "OFFB_SW",
                   "ARM_SW", "LOITER_SW")),
    *(iparam(f"COM_FLTMODE{i}", -1, -1, 100, f"flight mode of mode-switch slot {i}, -1 = unassigned" + _SETUP)
      for i in range(1, 7)),
    iparam("RC_CHAN_CNT", 0, 0, 18, "RC channels found at calibration" + _SETUP),
    iparam("BAT1_SOURCE", 0, -1, 2, "battery 1 monitoring: -1 disabled, 0 power module (the plant's "
           "BATTERY_STATUS), 1 external, 2 ESCs"),
    iparam("BAT1_N_CELLS", 12, 1, 50, "battery 1 cells in series" + _SETUP),
    fparam("BAT1_V_CHARGED", 4.05, 0.0, 10.0, "battery 1 cell voltage when full [V]" + _SETUP),
    fparam("BAT1_V_EMPTY", 3.6, 0.0, 10.0, "battery 1 cell voltage when empty [V]" + _SETUP),
    fparam("BAT1_CAPACITY", -1.0, -1.0, 100000, "battery 1 capacity [mAh], -1 = unknown" + _SETUP),
    fparam("BAT1_V_DIV", -1.0, -1.0, 1000, "battery 1 voltage divider, -1 = board default" + _SETUP),
    fparam("BAT1_A_PER_V", -1.0, -1.0, 1000, "battery 1 current per shunt volt, -1 = board default" + _SETUP),
    iparam("SYS_AUTOCONFIG", 0, 0, 2, "reset parameters at boot: 0 keep" + _SETUP),
    iparam("SYS_PARAM_VER", 1, 0, 2**31 - 1, "parameter set version" + _SETUP),
    iparam("SYS_HAS_MAG", 1, 0, 1, "the vehicle has a magnetometer"),
    iparam("SYS_HAS_BARO", 1, 0, 1, "the vehicle has a barometer"),
    *(iparam(f"CAL_MAG{i}_ID", 0, doc=f"calibrated magnetometer {i} device id, 0 = none") for i in (1, 2, 3)),
    *(iparam(f"CAL_MAG{i}_ROT", -1, -1, 40, f"magnetometer {i} rotation, -1 = internal" + _SETUP)
      for i in range(4)),
    iparam("SENS_BOARD_ROT", 0, 0, 40, "autopilot board rotation, 0 = none" + _SETUP),
    *(fparam(f"SENS_BOARD_{axis}_OFF", 0.0, -45, 45, f"board {axis.lower()} alignment offset [deg]" + _SETUP)
      for axis in ("X", "Y", "Z")),
    fparam("SENS_DPRES_OFF", 0.0, doc="differential pressure offset [Pa]: no airspeed sensor" + _SETUP),
    iparam("TRIG_MODE", 0, 0, 4, "camera trigger: 0 disabled" + _SETUP),
    iparam("UAVCAN_ENABLE", 0, 0, 3, "UAVCAN/DroneCAN: 0 disabled" + _SETUP),
]

# Parameters every vehicle has. PX4 names where PX4 has one; ours use the SITL_ prefix.
COMMON_PARAMS = [
    iparam("SYS_AUTOSTART", 1, 1, 999999, "airframe id (non-zero: the vehicle is configured)"),
    iparam("CAL_GYRO0_ID", 1310988, doc="calibrated gyro device id (older MAVSDK reads it)"),
    iparam("CAL_ACC0_ID", 1310988, doc="calibrated accelerometer device id"),
    iparam("CAL_MAG0_ID", 197388, doc="calibrated magnetometer device id"),
    iparam("SYS_FAILURE_EN", 0, 0, 1, "allow MAV_CMD_INJECT_FAILURE"),
    fparam("MIS_TAKEOFF_ALT", 2.5, 0.5, 120, "default takeoff altitude above home [m]"),
    fparam("MIS_DIST_1WP", 900, 0, 10000, "max distance of the first waypoint from home [m], 0 = off"),
    fparam("MIS_DIST_WPS", 2000, 0, 10000, "max distance between consecutive waypoints [m], 0 = off"),
    iparam("MIS_WPL_HOME", 1, 0, 1, "a seq-0 waypoint at home (QGC WPL line 0) is home, not flown"),
    fparam("RTL_RETURN_ALT", 30, 0, 150, "RTL return altitude above home [m]"),
    fparam("NAV_ACC_RAD", 2.0, 0.05, 200, "default waypoint acceptance radius [m]"),
    fparam("MPC_XY_CRUISE", 5.0, 0.1, 20, "default horizontal cruise speed in missions [m/s]"),
    fparam("MPC_XY_VEL_MAX", 12.0, 0.1, 20, "maximum horizontal speed [m/s]"),
    fparam("FLW_TGT_HT", 8.0, 1.0, 100, "follow-me height above the target [m]"),
    fparam("FLW_TGT_DST", 8.0, 0.0, 100, "follow-me horizontal distance to the target [m] (0 = overhead)"),
    fparam("FLW_TGT_FA", 180.0, -180, 180, "follow-me angle relative to the target's heading [deg]"),
    fparam("FLW_TGT_RS", 0.1, 0.0, 1.0, "follow-me target position filter responsiveness"),
    fparam("FLW_TGT_MAX_VEL", 5.0, 0.0, 20, "follow-me maximum orbit velocity [m/s]"),
    iparam("FLW_TGT_ALT_M", 0, 0, 2, "follow-me altitude mode: 0 constant, 1 terrain, 2 track target"),
    # --- failsafes: PX4's names, ranges, defaults and action numbers (README "Failsafes") -----------
    fparam("COM_OF_LOSS_T", 1.0, 0.0, 60, "offboard setpoint timeout [s, wall clock]"),
    iparam("COM_OBL_RC_ACT", 0, 0, 7, "offboard-loss action: 0 position, 1 altitude, 2 stabilized (each: "
           "position control on the sticks while MANUAL_CONTROL streams, else hold), 3 return, 4 land, "
           "5 hold, 6 terminate, 7 disarm"),
    fparam("COM_DL_LOSS_T", 10.0, 5.0, 300, "GCS data-link loss timeout [s, wall clock]"),
    iparam("NAV_DLL_ACT", 0, 0, 6, "data-link loss action: 0 none, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm"),
    fparam("COM_RC_LOSS_T", 0.5, 0.0, 35, "manual control (MANUAL_CONTROL) loss timeout [s, wall clock]"),
    iparam("NAV_RCL_ACT", 2, 1, 7, "manual-control loss action (once MANUAL_CONTROL was in use, in a manual "
           "mode): 1 hold, 2 return, 3 land, 5 terminate, 6 disarm, 7 hold without a failsafe"),
    fparam("COM_POS_FS_EPH", 5.0, 0.5, 50, "horizontal accuracy needed to arm and fly [m]"),
    fparam("BAT_LOW_THR", 0.15, 0.12, 0.4, "battery low threshold (fraction): a warning"),
    fparam("BAT_CRIT_THR", 0.07, 0.05, 0.1, "battery critical threshold (fraction): COM_LOW_BAT_ACT"),
    fparam("BAT_EMERGEN_THR", 0.05, 0.03, 0.07, "battery emergency threshold (fraction): COM_LOW_BAT_ACT"),
    iparam("COM_LOW_BAT_ACT", 0, 0, 3, "battery failsafe: 0 warning, 1 return (an older PX4's), 2 land, "
           "3 return at critical, land at emergency"),
    iparam("SYS_FAIL_BAT_LVL", 0, 0, 3, "an injected wrong battery reads just below the threshold of: "
           "1 low, 2 critical, 3 emergency; 0 a fixed 12%"),
    iparam("GF_ACTION", 2, 0, 5, "geofence breach action: 0 none, 1 warning, 2 hold, 3 return, "
           "4 terminate (motors off), 5 land"),
    fparam("GF_MAX_HOR_DIST", 0.0, 0, 10000, "geofence: maximum horizontal distance from home [m], 0 = off"),
    fparam("GF_MAX_VER_DIST", 0.0, 0, 10000, "geofence: maximum height above home [m], 0 = off"),
    iparam("FD_FAIL_R", 60, 0, 180, "failure detector: roll limit [deg], 0 = off (in flight: motors off)"),
    iparam("FD_FAIL_P", 60, 0, 180, "failure detector: pitch limit [deg], 0 = off"),
    fparam("FD_FAIL_R_TTRI", 0.3, 0.02, 5, "failure detector: time beyond FD_FAIL_R that is a failure [s]"),
    fparam("FD_FAIL_P_TTRI", 0.3, 0.02, 5, "failure detector: time beyond FD_FAIL_P that is a failure [s]"),
    fparam("EKF2_GPS_P_GATE", 5.0, 1.0, 100, "estimator: GPS position innovation gate [standard deviations]"),
    iparam("COM_ARM_WO_GPS", 0, 0, 1, "allow arming without a GPS fix"),
    iparam("SITL_EST_TRUTH", 0, 0, 1, "estimator: 1 = use the plant's ground truth (debugging only)"),
    fparam("ATT_W_ACC", 0.2, 0.0, 2.0, "attitude filter: accelerometer correction gain [1/s]"),
    fparam("ATT_W_MAG", 0.5, 0.0, 2.0, "attitude filter: magnetometer (heading) correction gain [1/s]"),
    fparam("ATT_W_GYRO_BIAS", 0.05, 0.0, 1.0, "attitude filter: gyro-bias learning gain"),
    iparam("SDLOG_MODE", 0, -1, 0, "flight log (ULog): 0 from arming to disarming, -1 off (PX4's; its 1-2 not offered)"),
    iparam("MAV_HASH_CHK_EN", 1, 0, 1, "PARAM_SET _HASH_CHECK stops the parameter list (QGC's cache)"),
] + QGC_SETUP_PARAMS


def encode_bytewise(value, kind) -> float:
    """PARAM_VALUE.param_value carries the raw bytes of the value (PX4 / byte-wise encoding)."""
    if kind == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_bytewise(raw: float, kind):
    if kind == INT32:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return raw


class ParamStore:
    def __init__(self, definitions, path: str | None = None, log=print):
        self.defs = list(definitions)
        self.index_of = {d.name: i for i, d in enumerate(self.defs)}
        self.values = {d.name: d.default for d in self.defs}
        self.path = path
        self.log = log
        self.listeners = []          # callables(name, value) after a change
        if path:
            self._load()

    def __getitem__(self, name):
        return self.values[name]

    def definition(self, name) -> Param | None:
        i = self.index_of.get(name)
        return None if i is None else self.defs[i]

    def set(self, name, value):
        """Validate and store. Returns None on success or a MAV_PARAM_ERROR code."""
        d = self.definition(name)
        if d is None:
            return mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST
        if d.kind == INT32:
            if not math.isfinite(value) or value != int(value):
                return mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
            value = int(value)
        elif not math.isfinite(value):
            return mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
        if not d.min <= value <= d.max:
            return mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
        if self.values[name] != value:
            self.values[name] = value
            self._save()
            for listener in self.listeners:
                listener(name, value)
        return None

    def _load(self):
        try:
            with open(self.path) as f:
                stored = json.load(f)
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            self.log(f"[params] cannot read {self.path} ({exc}); using defaults")
            return
        for name, value in stored.items():
            if not isinstance(value, (int, float)) or self.set_quiet(name, value) is not None:
                self.log(f"[params] ignoring stored {name}={value!r} (unknown or out of range)")

    def set_quiet(self, name, value):
        d = self.definition(name)
        if d is None or not isinstance(value, (int, float)) or not d.min <= value <= d.max:
            return mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
        self.values[name] = int(value) if d.kind == INT32 else float(value)
        return None

    def _save(self):
        if not self.path:
            return
        changed = {d.name: self.values[d.name] for d in self.defs if self.values[d.name] != d.default}
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        tmp = f"{self.path}.tmp"
        with open(tmp, "w") as f:
            json.dump(changed, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)


HASH_CHECK = "_HASH_CHECK"
HASH_INDEX = 65535              # PARAM_VALUE.param_index is a uint16: PX4's -1
LIST_BURST = 10                 # PARAM_VALUEs of a list per pump() ...
LIST_BURST_INTERVAL_S = 0.01    # ... at most this often (wall clock): about 1000 a second, so a PARAM_SET
                                # _HASH_CHECK that follows the hash arrives while the list still runs


def _crc32_part(data: bytes, state: int) -> int:
    """PX4's crc32part() (and QGC's QGC::crc32): the CRC-32 update with no inversion on either side."""
    return zlib.crc32(data, state ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


def param_hash(store) -> int:
    """PX4's param_hash_check(): CRC-32 over each parameter's name then its 4 value bytes, in name order."""
    crc = 0
    for name in sorted(store.values):
        d = store.definition(name)
        value = store.values[name]
        raw = struct.pack("<i", int(value)) if d.kind == INT32 else struct.pack("<f", value)
        crc = _crc32_part(raw, _crc32_part(name.encode(), crc))
    return crc


class ParamService:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE / PARAM_ERROR, as PX4 serves them.

    A list goes out paced by pump() (one list per client), led by the `_HASH_CHECK` value (index 65535,
    type UINT32, the CRC of param_hash): a GCS whose cache matches answers PARAM_SET _HASH_CHECK and
    the rest of the list is not sent. A new PARAM_REQUEST_LIST while one runs restarts it without the hash.
    """

    def __init__(self, store: ParamStore):
        self.store = store
        self.lists = {}              # client -> [reply, next index (-1: the hash first)]
        self.next_burst_wall = 0.0

    @property
    def sending(self) -> bool:
        return bool(self.lists)

    def value_message(self, index: int):
        d = self.store.defs[index]
        return mavlink.MAVLink_param_value_message(
            d.name.encode(), encode_bytewise(self.store.values[d.name], d.kind), d.kind,
            len(self.store.defs), index)

    def hash_message(self):
        raw = struct.unpack("<f", struct.pack("<I", param_hash(self.store)))[0]
        return mavlink.MAVLink_param_value_message(HASH_CHECK.encode(), raw, mavlink.MAV_PARAM_TYPE_UINT32,
                                                   len(self.store.defs), HASH_INDEX)

    def handle(self, msg, reply, broadcast):
        """`reply(msg)` answers the sender's link; `broadcast(msg)` goes to every link."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            self._start_list(reply)
        elif kind == "PARAM_REQUEST_READ":
            self._read(msg, reply)
        elif kind == "PARAM_SET":
            self._set(msg, reply, broadcast)

    def _start_list(self, reply):
        client = _client(reply)
        running = self.lists.get(client)
        self.lists[client] = [reply, 0 if running else -1]
        self.pump(force=True)

    def pump(self, wall=None, force=False):
        """Send the next burst of every running list, if one is due (the autopilot's loop calls this)."""
        if not self.lists:
            return
        wall = time.monotonic() if wall is None else wall
        if not force and wall < self.next_burst_wall:
            return
        self.next_burst_wall = wall + LIST_BURST_INTERVAL_S
        count = len(self.store.defs)
        for client, entry in list(self.lists.items()):
            reply, index = entry
            for _ in range(LIST_BURST):
                if index >= count:
                    break
                reply(self.hash_message() if index < 0 else self.value_message(index))
                index += 1
            if index >= count:
                del self.lists[client]
            else:
                entry[1] = index

    @staticmethod
    def _name(msg) -> str:
        raw = msg.param_id
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return raw.split("\x00", 1)[0]

    def _error(self, msg, name, index, code):
        return mavlink.MAVLink_param_error_message(
            msg.get_srcSystem(), msg.get_srcComponent(), name.encode()[:16], index, code)

    def _read(self, msg, reply):
        if msg.param_index >= 0:
            if msg.param_index < len(self.store.defs):
                reply(self.value_message(msg.param_index))
            else:
                reply(self._error(msg, "", msg.param_index, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST))
            return
        name = self._name(msg)
        if name == HASH_CHECK:
            reply(self.hash_message())
            return
        index = self.store.index_of.get(name)
        if index is None:
            reply(self._error(msg, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST))
        else:
            reply(self.value_message(index))

    def _set(self, msg, reply, broadcast):
        name = self._name(msg)
        if name == HASH_CHECK:           # the GCS has the list cached: whatever the value, stop sending it
            if self.store["MAV_HASH_CHK_EN"]:
                self.lists.pop(_client(reply), None)
            return
        d = self.store.definition(name)
        if d is None:
            reply(self._error(msg, name, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST))
            return
        value = decode_bytewise(msg.param_value, d.kind)
        error = self.store.set(name, value)
        if error is not None:
            reply(self._error(msg, name, self.store.index_of[name], error))
            reply(self.value_message(self.store.index_of[name]))   # the value that stays
            return
        broadcast(self.value_message(self.store.index_of[name]))


def _client(reply):
    """The client a reply function answers (a link's peer: its send and send_important are one client)."""
    return getattr(reply, "__self__", reply)
