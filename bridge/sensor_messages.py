"""The slower sensors' readings as the MAVLink messages an autopilot receives them in (DESIGN 3):
HIL_GPS, LANDING_TARGET (the downward camera), BATTERY_STATUS. The world packs them on the plant
link; a vehicle hosting its own plant builds the same messages in its process.

Each function returns the message's field values in declaration order (message class first).
"""
import collections
import math

from pymavlink.dialects.v20 import common as mavlink

from .plants.state import TruthState


def hil_gps(fix: dict, time_usec: int):
    vn, ve, vd = fix["vel_ned"]
    cog = math.degrees(math.atan2(ve, vn)) % 360.0
    return (
        mavlink.MAVLink_hil_gps_message, time_usec, 3, int(round(fix["lat_deg"] * 1e7)),
        int(round(fix["lon_deg"] * 1e7)), int(round(fix["alt_m"] * 1000)), int(fix["eph_m"] * 100),
        int(fix["epv_m"] * 100), int(round(math.hypot(vn, ve) * 100)), int(round(vn * 100)), int(round(ve * 100)),
        int(round(vd * 100)), int(round(cog * 100)) % 36000, fix["satellites"], 0, 0)


def landing_target(seen: dict, time_usec: int):
    return (
        mavlink.MAVLink_landing_target_message, time_usec, 0, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
        seen["angle_x"], seen["angle_y"], seen["distance"], 0.5, 0.5, *seen["offset_ned"],
        [1.0, 0.0, 0.0, 0.0], mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)


def battery_status(truth: TruthState):
    cells = [65535] * 10
    cells[0] = min(int(truth.battery_voltage_v * 1000), 65534)
    return (
        mavlink.MAVLink_battery_status_message, 0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
        2500, cells, int(truth.battery_current_a * 100), -1, -1, int(round(truth.battery_remaining * 100)), 0,
        mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)


_RECORDS = {}


def message(fields):
    """The message as a record with the message's field names (what the autopilot's handlers read),
    without a pymavlink message's construction cost: a vehicle hosting its plant makes one per GPS fix
    and camera frame."""
    cls, *values = fields
    record = _RECORDS.get(cls)
    if record is None:
        record = _RECORDS[cls] = collections.namedtuple(cls.msgname, cls.fieldnames)
    return record(*values)
