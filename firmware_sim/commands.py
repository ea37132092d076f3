"""Command microservice: every COMMAND_LONG and COMMAND_INT gets exactly one COMMAND_ACK, addressed
to its sender. Handlers are idempotent, so a client's retries (same command, confirmation 0) get the
same answer and change nothing twice.
"""
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from .commander import FORCE_ARM_MAGIC

C = mavlink
ACCEPTED, DENIED, UNSUPPORTED, FAILED = (C.MAV_RESULT_ACCEPTED, C.MAV_RESULT_DENIED, C.MAV_RESULT_UNSUPPORTED,
                                         C.MAV_RESULT_FAILED)
TEMPORARILY_REJECTED = C.MAV_RESULT_TEMPORARILY_REJECTED
RELATIVE_FRAMES = (C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
# Messages QGC and MAVSDK ask for that we do not implement: say so at once, they move on.
KNOWN_UNSUPPORTED_REQUESTS = set()
AVAILABLE_MODES_ID = 435          # REQUEST_MESSAGE param2: 0 all modes, else the 1-based mode index
MAV_CMD_REQUEST_PROTOCOL_VERSION = 519
PROTOCOL_VERSION_ID = 300         # protocol_messages.py (not in pymavlink's dialect)
COMPONENT_METADATA, COMPONENT_INFORMATION = 397, 395      # component_metadata.py (not in pymavlink's dialect)


@dataclass
class Command:
    """A COMMAND_LONG or COMMAND_INT, normalised: lat/lon in degrees, altitude in metres."""
    command: int
    params: tuple            # p1..p4
    lat_deg: float
    lon_deg: float
    alt_m: float
    frame: int
    is_int: bool

    @classmethod
    def from_message(cls, msg):
        if msg.get_type() == "COMMAND_INT":
            lat = msg.x * 1e-7 if msg.x not in (0, 2**31 - 1) else math.nan
            lon = msg.y * 1e-7 if msg.y not in (0, 2**31 - 1) else math.nan
            return cls(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4), lat, lon, msg.z, msg.frame, True)
        return cls(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4), msg.param5, msg.param6,
                   msg.param7, C.MAV_FRAME_GLOBAL, False)

    def p(self, i, default=math.nan):
        v = self.params[i - 1]
        return default if v is None or not math.isfinite(v) else v


class CommandService:
    def __init__(self, ap):
        self.ap = ap
        h = C
        self.handlers = {
            h.MAV_CMD_COMPONENT_ARM_DISARM: self.arm_disarm,
            h.MAV_CMD_DO_SET_MODE: self.do_set_mode,
            h.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda c: self.mode("AUTO.RTL"),
            h.MAV_CMD_NAV_TAKEOFF: self.takeoff,
            h.MAV_CMD_NAV_LAND: self.land,
            h.MAV_CMD_DO_REPOSITION: self.reposition,
            h.MAV_CMD_MISSION_START: self.mission_start,
            h.MAV_CMD_DO_SET_MISSION_CURRENT: self.set_mission_current,
            h.MAV_CMD_DO_CHANGE_SPEED: self.change_speed,
            h.MAV_CMD_DO_SET_HOME: self.set_home,
            h.MAV_CMD_SET_MESSAGE_INTERVAL: self.set_message_interval,
            h.MAV_CMD_GET_MESSAGE_INTERVAL: self.get_message_interval,
            h.MAV_CMD_REQUEST_MESSAGE: self.request_message,
            h.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda c: self._send_message(h.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
            h.MAV_CMD_GET_HOME_POSITION: lambda c: self._send_message(h.MAVLINK_MSG_ID_HOME_POSITION),
            MAV_CMD_REQUEST_PROTOCOL_VERSION: lambda c: self._send_message(PROTOCOL_VERSION_ID),
            h.MAV_CMD_RUN_PREARM_CHECKS: self.run_prearm_checks,
            h.MAV_CMD_INJECT_FAILURE: self.inject_failure,
            h.MAV_CMD_CONDITION_YAW: self.condition_yaw,
            h.MAV_CMD_DO_FOLLOW: lambda c: self.mode("AUTO.FOLLOW_TARGET"),
            h.MAV_CMD_PREFLIGHT_CALIBRATION: self.preflight_calibration,
        }
        self.handlers.update(ap.vehicle_commands(self))
        self._after_ack = []

    def handle(self, msg, reply):
        cmd = Command.from_message(msg)
        self._after_ack = []
        handler = self.handlers.get(cmd.command)
        try:
            outcome = handler(cmd) if handler else UNSUPPORTED
        except Exception as exc:          # a bad command must not take the autopilot down
            self.ap.statustext(f"Command {cmd.command} failed: {exc}", 3)
            outcome = FAILED
        result, text = outcome if isinstance(outcome, tuple) else (outcome, None)
        reply(C.MAVLink_command_ack_message(cmd.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        if text:
            self.ap.statustext(text, 4 if result != ACCEPTED else 6)
        for answer in self._after_ack:      # requested messages follow their ACK
            reply(answer)

    # --- helpers -----------------------------------------------------------------------------------
    def mode(self, name):
        reason = self.ap.commander.set_mode(name)
        return (DENIED, reason) if reason else ACCEPTED

    @staticmethod
    def refused(reason):
        return (DENIED, reason) if reason else ACCEPTED

    def _send_message(self, msg_id):
        builder = self.ap.telemetry.builders.get(msg_id)
        if builder is None:
            return UNSUPPORTED
        msg = builder()
        if msg is None:
            return TEMPORARILY_REJECTED
        self._after_ack.append(msg)
        return ACCEPTED

    # --- handlers ----------------------------------------------------------------------------------
    def arm_disarm(self, c):
        force = int(c.p(2, 0)) in FORCE_ARM_MAGIC
        if c.p(1, 0) >= 0.5:
            if self.ap.calibration.busy:          # PX4 refuses this before any check, forced or not
                return TEMPORARILY_REJECTED, "Arming denied: calibrating"
            return self.refused(self.ap.commander.arm(force))
        # PX4 disarms a ground vehicle wherever it is (Commander::disarm): its land detector calls an
        # armed UGV "in air" (navigator.py), which must not lock it armed.
        return self.refused(self.ap.commander.disarm(force or not self.ap.navigator.guide.can_fly))

    def do_set_mode(self, c):
        base = int(c.p(1, 0))
        if not base & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED, "Mode change denied: only PX4 custom modes are supported"
        return self.refused(self.ap.commander.set_mode_px4(c.p(2, 0), c.p(3, 0)))

    def takeoff(self, c):
        return DENIED, "Takeoff denied: a ground rover cannot take off"

    def land(self, c):
        return DENIED, "Land denied: a ground rover cannot land"

    def reposition(self, c):
        est = self.ap.est
        if est.frame is None:
            return TEMPORARILY_REJECTED, "Reposition denied: no position estimate"
        here = est.geodetic()
        lat = c.lat_deg if math.isfinite(c.lat_deg) else here[0]
        lon = c.lon_deg if math.isfinite(c.lon_deg) else here[1]
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return DENIED, "Reposition denied: invalid coordinates"
        alt = c.alt_m if math.isfinite(c.alt_m) else here[2]
        if c.frame in RELATIVE_FRAMES and math.isfinite(c.alt_m) and self.ap.state.home:
            alt = c.alt_m + self.ap.state.home.alt_m
        ned = est.frame.to_ned(lat, lon, alt)
        if not math.isfinite(c.lat_deg) and not math.isfinite(c.lon_deg):     # pause: hold where it can stop
            ned = (*self.ap.navigator.braking_point()[:2], ned[2])
        if math.hypot(ned[0], ned[1]) > max(self.ap.params["MIS_DIST_1WP"], 1.0) * 10:
            return DENIED, "Reposition denied: target too far away"
        speed = c.p(1)
        if math.isfinite(speed) and speed > 0:
            self.ap.navigator.cruise_speed = speed
        flags = int(c.p(2, 0))
        if flags & 1 or self.ap.state.mode == "AUTO.LOITER":
            reason = self.ap.commander.set_mode("AUTO.LOITER")
            if reason:
                return DENIED, reason
        elif self.ap.state.mode != "AUTO.LOITER":
            return DENIED, "Reposition denied: not in hold mode (set the change-mode flag)"
        self.ap.navigator.reposition(ned, c.p(4))
        return ACCEPTED

    def mission_start(self, c):
        first = int(c.p(1, 0))
        if not self.ap.missions.mission:
            return DENIED, "Mission start denied: no mission uploaded"
        if first > 0 and not self.ap.navigator.set_current(first):
            return DENIED, f"Mission start denied: no item {first}"
        return self.mode("AUTO.MISSION")

    def set_mission_current(self, c):
        seq = int(c.p(1, -1))
        if not self.ap.navigator.set_current(seq):
            return DENIED, f"Set current denied: no mission item {seq}"
        self.ap.broadcast(self.ap.telemetry.mission_current())
        return ACCEPTED

    def change_speed(self, c):
        speed = c.p(2)
        if not math.isfinite(speed) or speed == -1:
            return ACCEPTED           # -1: no change (MAVLink spec)
        if speed <= 0 or speed > self.ap.params["MPC_XY_VEL_MAX"]:
            return DENIED, f"Speed change denied: {speed:.1f} m/s outside (0, MPC_XY_VEL_MAX]"
        self.ap.navigator.cruise_speed = speed
        return ACCEPTED

    def set_home(self, c):
        if c.p(1, 0) >= 0.5:
            return self.refused(self.ap.commander.set_home_here())
        alt = c.alt_m
        return self.refused(self.ap.commander.set_home(c.lat_deg, c.lon_deg, alt))

    def set_message_interval(self, c):
        msg_id, interval = int(c.p(1, -1)), c.p(2, 0)
        refusal = self.ap.telemetry.interval_refusal(msg_id, interval)
        if refusal is not None:
            return refusal
        self.ap.telemetry.set_interval(msg_id, interval)
        return ACCEPTED

    def get_message_interval(self, c):
        msg_id = int(c.p(1, -1))
        self._after_ack.append(C.MAVLink_message_interval_message(msg_id, self.ap.telemetry.interval_us(msg_id)))
        return ACCEPTED

    def request_message(self, c):
        msg_id = int(c.p(1, -1))
        if msg_id in KNOWN_UNSUPPORTED_REQUESTS:
            return UNSUPPORTED
        if msg_id in (COMPONENT_METADATA, COMPONENT_INFORMATION):
            return self._component_metadata(msg_id)
        if msg_id == C.MAVLINK_MSG_ID_PARAM_VALUE:
            return UNSUPPORTED
        if msg_id == AVAILABLE_MODES_ID:
            return self.available_modes(int(c.p(2, 0)))
        return self._send_message(msg_id)

    def _component_metadata(self, msg_id):
        """Where the general metadata file is (MAVLink FTP) and its CRC; it lists the parameter file."""
        boot_ms = int(self.ap.clock.sim_s * 1000)
        metadata = self.ap.metadata
        self._after_ack.append(metadata.component_metadata(boot_ms) if msg_id == COMPONENT_METADATA
                               else metadata.component_information(boot_ms))
        return ACCEPTED

    def available_modes(self, index):
        """One AVAILABLE_MODES per mode (index 0), or the one asked for."""
        count = len(self.ap.allowed_modes())
        if not 0 <= index <= count:
            return DENIED, f"Available modes: no mode {index} (the vehicle has {count})"
        for i in range(1, count + 1) if index == 0 else (index,):
            self._after_ack.append(self.ap.telemetry.available_modes(i))
        return ACCEPTED

    def run_prearm_checks(self, c):
        if self.ap.state.armed:
            return DENIED, "Pre-arm checks: vehicle is armed"
        reason = "calibrating" if self.ap.calibration.busy else self.ap.commander.prearm_failure()
        self.ap.statustext(f"Preflight fail: {reason}" if reason else "Pre-arm checks passed", 4 if reason else 6)
        return ACCEPTED

    def preflight_calibration(self, c):
        """calibration.py; params 5 and 6 of a COMMAND_INT arrive as x, y (degrees here, as PX4 scales them)."""
        p5, p6 = (v if math.isfinite(v) else 0.0 for v in (c.lat_deg, c.lon_deg))
        return self.ap.calibration.command((c.p(1, 0), c.p(2, 0), c.p(3, 0), c.p(4, 0), p5, p6), self.ap.state.armed)

    def inject_failure(self, c):
        if not self.ap.params["SYS_FAILURE_EN"]:
            return DENIED, "Failure injection disabled (set SYS_FAILURE_EN=1)"
        unit, kind = int(c.p(1, -1)), int(c.p(2, -1))
        if unit == C.FAILURE_UNIT_SYSTEM_BATTERY and kind in (C.FAILURE_TYPE_OK, C.FAILURE_TYPE_WRONG):
            # The battery monitor reads wrong: see Commander.battery_fault_remaining (SYS_FAIL_BAT_LVL).
            self.ap.battery_fault = kind == C.FAILURE_TYPE_WRONG
            return ACCEPTED, f"Failure injected: battery {'reads low' if self.ap.battery_fault else 'ok'}"
        if unit == C.FAILURE_UNIT_SENSOR_GPS and kind == C.FAILURE_TYPE_WRONG:
            self.ap.est.gps_wrong = True       # the receiver's fixes jump (estimator.GPS_WRONG_OFFSET_M)
            return ACCEPTED, "Failure injected: GPS position wrong"
        if unit != C.FAILURE_UNIT_SENSOR_GPS or kind not in (C.FAILURE_TYPE_OK, C.FAILURE_TYPE_OFF):
            return UNSUPPORTED
        failed = kind == C.FAILURE_TYPE_OFF
        self.ap.est.gps_wrong = False
        self.ap.state.gps_failure = failed
        self.ap.est.gps_blocked = failed
        if failed:
            self.ap.est.gps_fix = False
        return ACCEPTED, f"Failure injected: GPS {'off' if failed else 'ok'}"

    def condition_yaw(self, c):
        if self.ap.state.mode != "AUTO.LOITER":
            return DENIED, "Yaw command denied: only in hold mode"
        heading = c.p(1)
        if not math.isfinite(heading):
            return DENIED, "Yaw command denied: invalid heading"
        yaw = math.radians(heading)
        if c.p(4, 0) >= 0.5:        # relative
            yaw += self.ap.est.euler[2] * (1 if c.p(3, 1) >= 0 else -1)
        self.ap.navigator.hold_yaw = yaw
        return ACCEPTED
