"""What the fuzzer knows of MAVLink, read from pymavlink's generated common dialect (not hand-listed):
each message's fields with their C type, array length and enum, the extreme values of every type,
and which messages and commands our autopilot and world handle (weighted heavily by the strategies).
"""
import math
import os
import struct

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

M = mavlink
MESSAGES = {cls.msgname: cls for cls in mavlink.mavlink_map.values()}

INT_RANGES = {"int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-2**15, 2**15 - 1),
              "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
              "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}
FLOAT32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
FLOAT_EXTREMES = (0.0, -0.0, math.nan, math.inf, -math.inf, FLOAT32_MAX, -FLOAT32_MAX, 1e-45, -1.0, 1.0,
                  3e9, -3e9, 65536.0, 1e7, 2**31)

# The GCS-facing messages autopilot.py's handle_gcs dispatches (with params.py and mission.py).
GCS_HANDLED = ("HEARTBEAT", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "MISSION_REQUEST_LIST",
               "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_SET_CURRENT", "MISSION_ACK", "MISSION_ITEM_INT",
               "MISSION_ITEM", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "FOLLOW_TARGET",
               "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET",
               "MANUAL_CONTROL", "PING", "TIMESYNC", "FILE_TRANSFER_PROTOCOL", "LANDING_TARGET", "SETUP_SIGNING",
               "LOG_REQUEST_LIST", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_ERASE")
# Writes the vehicle acknowledges: not in the random stream, but in the writes phase (writes.py), where
# each acknowledged change is recorded. SETUP_SIGNING stays in the stream, addressed to another system.
GCS_WRITES = ("PARAM_SET", "MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_WRITE_PARTIAL_LIST")
# The commands commands.py and heli/commands.py handle (COMMAND_LONG / COMMAND_INT).
HANDLED_COMMANDS = (
    M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_MISSION_START, M.MAV_CMD_DO_SET_MISSION_CURRENT,
    M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_SET_HOME, M.MAV_CMD_SET_MESSAGE_INTERVAL,
    M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    M.MAV_CMD_GET_HOME_POSITION, M.MAV_CMD_RUN_PREARM_CHECKS, M.MAV_CMD_INJECT_FAILURE, M.MAV_CMD_CONDITION_YAW,
    M.MAV_CMD_DO_FOLLOW, M.MAV_CMD_DO_ORBIT, M.MAV_CMD_REQUEST_PROTOCOL_VERSION)
# The world's end of the plant link reads these (mavwire.AUTOPILOT_TO_PLANT), the autopilot's end those.
WORLD_HANDLED = ("HIL_ACTUATOR_CONTROLS", "COMMAND_LONG")
PLANT_TO_AUTOPILOT = ("HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "BATTERY_STATUS", "LANDING_TARGET",
                      "COMMAND_ACK")


def fields(cls):
    """(name, C type, array length or 0, enum name or None) of a message, in declared order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    enums = getattr(cls, "fieldenums_by_name", {})
    return [(name, ctype, lengths[name], enums.get(name)) for name, ctype in zip(cls.fieldnames, cls.fieldtypes)]


def enum_values(enum_name):
    """The defined values of an enum (its *_ENUM_END sentinel left out)."""
    entries = mavlink.enums.get(enum_name, {})
    return sorted(v for v, e in entries.items() if not e.name.endswith("_ENUM_END"))


def crc_extra(msg_id):
    cls = mavlink.mavlink_map.get(msg_id)
    return None if cls is None else cls.crc_extra
