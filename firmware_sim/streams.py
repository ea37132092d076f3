"""Telemetry: the messages a vehicle sends unasked, their rates (SET_MESSAGE_INTERVAL), and the same
builders serving MAV_CMD_REQUEST_MESSAGE.

Rates run on simulated time; HEARTBEAT also has a wall-clock floor of 1 Hz so that a client never
sees the vehicle vanish while the world is paused or slower than real time. At a large speed-up a
10 Hz stream would reach a client at hundreds of Hz of wall time, which no GCS can use: each default
stream is also capped at MAX_WALL_RATE_HZ of wall time on average (a rate a client set explicitly is
honoured in simulated time). The cap is a token bucket holding WALL_BURST_S of that rate: the world
runs unwatched vehicles a batch of steps at a time, and a batch's messages come out together without
being thinned. Telemetry never feeds back into the simulation, so the cap keeps runs deterministic.
"""
import math
import os
import subprocess
import time

from pymavlink.dialects.v20 import common as mavlink

from . import modes
from .protocol_messages import (AVAILABLE_MODES_ID, AVAILABLE_MODES_MONITOR_ID, CURRENT_MODE_ID, PROTOCOL_VERSION_ID,
                                available_modes, available_modes_monitor, current_mode, protocol_version)

C = mavlink
S = mavlink  # sensor bit names
SENSOR_BITS = (C.MAV_SYS_STATUS_SENSOR_3D_GYRO | C.MAV_SYS_STATUS_SENSOR_3D_ACCEL | C.MAV_SYS_STATUS_SENSOR_3D_MAG |
               C.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | C.MAV_SYS_STATUS_SENSOR_GPS | C.MAV_SYS_STATUS_AHRS |
               C.MAV_SYS_STATUS_SENSOR_BATTERY | C.MAV_SYS_STATUS_GEOFENCE | C.MAV_SYS_STATUS_PREARM_CHECK |
               C.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
CAPABILITIES = (C.MAV_PROTOCOL_CAPABILITY_MISSION_INT | C.MAV_PROTOCOL_CAPABILITY_COMMAND_INT |
                C.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE |
                C.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED |
                C.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT |
                C.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | C.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY |
                C.MAV_PROTOCOL_CAPABILITY_FTP)
MAX_WALL_RATE_HZ = 50.0
WALL_BURST_S = 2.0                    # the bucket: a second's batch of steps at 2x passes whole
# HEARTBEAT system_status while a failsafe's action is in force (Commander names its cause); else CRITICAL.
FAILSAFE_STATUS = {"battery emergency": C.MAV_STATE_EMERGENCY, "terminated": C.MAV_STATE_FLIGHT_TERMINATION}
FLIGHT_SW_VERSION = 0x010F00FF        # reported as PX4 1.15.0 release: QGC's PX4 plugin needs >= 1.4.1

DEFAULT_RATES_HZ = {
    C.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    C.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    C.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    C.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    C.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    C.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    C.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    C.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    C.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    C.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    C.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    # PX4's "normal" (GCS link) rates of the streams below (mavlink_main.cpp); HIGHRES_IMU is asked for.
    C.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    C.MAVLINK_MSG_ID_ATTITUDE_TARGET: 2.0,
    C.MAVLINK_MSG_ID_RC_CHANNELS: 5.0,
    C.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 0.5,
    C.MAVLINK_MSG_ID_VIBRATION: 0.1,
    CURRENT_MODE_ID: 0.5,
    C.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS: 2.0,      # while in Orbit mode: QGC draws the circle from it
}
# The fastest a client may set a stream: the vehicle's control cycle (no new data comes faster).
MAX_RATE_HZ = {"rover": 50.0, "heli": 400.0}
# MAV_STANDARD_MODE of our modes (PX4's mapping; a rover has no position-hold or orbit standard mode).
STANDARD_MODES = {"POSCTL": 1, "POSCTL.ORBIT": 2, "AUTO.RTL": 5, "AUTO.MISSION": 6, "AUTO.LAND": 7,
                  "AUTO.TAKEOFF": 8}
ROVER_STANDARD_MODES = {"AUTO.RTL": 5, "AUTO.MISSION": 6}
MODE_NAMES = {"MANUAL": "Manual", "POSCTL": "Position", "POSCTL.ORBIT": "Orbit", "AUTO.TAKEOFF": "Takeoff",
              "AUTO.LOITER": "Hold", "AUTO.MISSION": "Mission", "AUTO.RTL": "Return", "AUTO.LAND": "Land",
              "AUTO.FOLLOW_TARGET": "Follow Me", "AUTO.PRECLAND": "Precision Land", "OFFBOARD": "Offboard"}
NOT_USER_SELECTABLE = {"AUTO.PRECLAND"}          # entered by a landing, as PX4's
MODE_PROPERTY_NOT_USER_SELECTABLE = 2


class Telemetry:
    def __init__(self, ap):
        self.ap = ap
        self.intervals_s = {mid: 1.0 / hz for mid, hz in DEFAULT_RATES_HZ.items()}
        self.next_due = {mid: 0.0 for mid in self.intervals_s}
        self.last_heartbeat_wall = -math.inf
        self.next_any_due = 0.0
        self.tokens = {}                 # msg id -> (messages the wall-clock cap allows now, at wall time)
        self.client_set = set()          # streams whose rate a client chose: no wall-clock cap
        self.builders = {
            C.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            C.MAVLINK_MSG_ID_ORBIT_EXECUTION_STATUS: self.orbit_execution_status,
            C.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            C.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            C.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            C.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            C.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            C.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            C.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            C.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            C.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
            C.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            C.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            C.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: self.nav_controller_output,   # on request
            C.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            C.MAVLINK_MSG_ID_ATTITUDE_TARGET: self.attitude_target,
            C.MAVLINK_MSG_ID_RC_CHANNELS: self.rc_channels,
            C.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self.estimator_status,
            C.MAVLINK_MSG_ID_VIBRATION: self.vibration,
            C.MAVLINK_MSG_ID_HIGHRES_IMU: self.highres_imu,
            CURRENT_MODE_ID: self.current_mode,
            AVAILABLE_MODES_MONITOR_ID: self.available_modes_monitor,          # on request
            PROTOCOL_VERSION_ID: self.protocol_version,                       # on request
        }
        self.max_rate_hz = MAX_RATE_HZ.get(ap.kind, 50.0)
        self.git_hash8 = git_hash8()

    # --- scheduling ---------------------------------------------------------------------------
    ON_REQUEST_ONLY = {C.MAVLINK_MSG_ID_AUTOPILOT_VERSION, AVAILABLE_MODES_ID, PROTOCOL_VERSION_ID}

    def interval_refusal(self, msg_id, interval_us):
        """Why MAV_CMD_SET_MESSAGE_INTERVAL cannot be honoured (MAV_RESULT, text), or None."""
        if msg_id not in self.builders or msg_id in self.ON_REQUEST_ONLY:
            return C.MAV_RESULT_UNSUPPORTED, None
        if not math.isfinite(interval_us):
            return C.MAV_RESULT_DENIED, "Message interval denied: not a number"
        if interval_us > 0 and 1e6 / interval_us > self.max_rate_hz * (1 + 1e-6):
            return C.MAV_RESULT_DENIED, (f"Message interval denied: {1e6 / interval_us:.0f} Hz is above the "
                                         f"{self.max_rate_hz:.0f} Hz of the vehicle's control cycle")
        return None

    def set_interval(self, msg_id, interval_us):
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 stop, 0 default, >0 interval in us (as asked;
        interval_refusal() says which the vehicle cannot honour)."""
        if self.interval_refusal(msg_id, interval_us) is not None:
            return False
        if interval_us == 0:
            self.client_set.discard(msg_id)
        else:
            self.client_set.add(msg_id)
        if interval_us < 0:
            self.intervals_s.pop(msg_id, None)
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ.get(msg_id)
            if hz:
                self.intervals_s[msg_id] = 1.0 / hz
            else:
                self.intervals_s.pop(msg_id, None)
        else:
            self.intervals_s[msg_id] = interval_us * 1e-6
        self.next_due[msg_id] = self.ap.clock.sim_s
        self.next_any_due = self.ap.clock.sim_s
        return True

    def interval_us(self, msg_id):
        interval = self.intervals_s.get(msg_id)
        return -1 if interval is None else int(interval * 1e6)

    def tick(self):
        now = self.ap.clock.sim_s
        if now + 1e-9 < self.next_any_due:
            return                      # (the wall-clock heartbeat floor is the main loop's housekeeping)
        wall = time.monotonic()
        if not self.ap.listened():      # nobody listening: only the HEARTBEAT that lets clients find us
            self._heartbeat_only(now, wall)
            return
        for mid, interval in self.intervals_s.items():
            if now + 1e-9 >= self.next_due.get(mid, 0.0):
                self.next_due[mid] = max(self.next_due.get(mid, 0.0) + interval, now)
                if mid not in self.client_set and not self._within_wall_cap(mid, wall):
                    continue
                msg = self.builders[mid]()
                if msg is not None:
                    self.ap.broadcast(msg)
        self.next_any_due = min((self.next_due[m] for m in self.intervals_s), default=math.inf)

    def _heartbeat_only(self, now, wall):
        """The streams' schedule with nobody listening: the HEARTBEAT on its own; the other streams
        pick up at their next interval once a client speaks."""
        hb = C.MAVLINK_MSG_ID_HEARTBEAT
        interval = self.intervals_s.get(hb)
        if interval is None:
            self.next_any_due = math.inf
            return
        if now + 1e-9 >= self.next_due.get(hb, 0.0):
            self.next_due[hb] = max(self.next_due.get(hb, 0.0) + interval, now)
            if self._within_wall_cap(hb, wall):
                self.ap.broadcast(self.heartbeat())
        self.next_any_due = self.next_due[hb]

    def _within_wall_cap(self, msg_id, wall):
        """Take a token of the stream's wall-clock bucket, if it has one (see the module's doc)."""
        tokens, at = self.tokens.get(msg_id, (WALL_BURST_S * MAX_WALL_RATE_HZ, wall))
        tokens = min(WALL_BURST_S * MAX_WALL_RATE_HZ, tokens + (wall - at) * MAX_WALL_RATE_HZ)
        if tokens < 1.0:
            self.tokens[msg_id] = (tokens, wall)
            return False
        self.tokens[msg_id] = (tokens - 1.0, wall)
        return True

    def heartbeat_floor(self):
        """1 Hz of wall time at least: HEARTBEAT, and SYS_STATUS too while the simulator is away (the
        sim-time streams stand still then, and the clients must see the sensors go unhealthy)."""
        if time.monotonic() - self.last_heartbeat_wall >= 1.0:
            self.ap.broadcast(self.heartbeat())
            if not self.ap.state.plant_ok:
                self.ap.broadcast(self.sys_status())

    # --- builders --------------------------------------------------------------------------------
    def heartbeat(self):
        s = self.ap.state
        base = C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if s.armed:
            base |= C.MAV_MODE_FLAG_SAFETY_ARMED
        if s.mode.startswith("AUTO"):
            base |= C.MAV_MODE_FLAG_AUTO_ENABLED | C.MAV_MODE_FLAG_GUIDED_ENABLED | C.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif s.mode == "OFFBOARD" or s.mode.startswith("POSCTL"):
            base |= C.MAV_MODE_FLAG_GUIDED_ENABLED | C.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif s.mode == "MANUAL":
            base |= C.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if not s.plant_ok and self.ap.cycles.connected_once:
            status = C.MAV_STATE_CRITICAL
        elif s.failsafe:
            status = FAILSAFE_STATUS.get(s.failsafe, C.MAV_STATE_CRITICAL)
        else:
            status = C.MAV_STATE_ACTIVE if s.armed else C.MAV_STATE_STANDBY
        self.last_heartbeat_wall = time.monotonic()
        return C.MAVLink_heartbeat_message(s.mav_type, C.MAV_AUTOPILOT_PX4, base, modes.encode(s.mode), status, 3)

    def sensor_health(self):
        s, e = self.ap.state, self.ap.est
        healthy = 0
        if s.plant_ok:
            healthy |= (C.MAV_SYS_STATUS_SENSOR_3D_GYRO | C.MAV_SYS_STATUS_SENSOR_3D_ACCEL |
                        C.MAV_SYS_STATUS_SENSOR_3D_MAG | C.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE |
                        C.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
            if e.gps_fix and not s.gps_failure and e.gps_rejected_since is None:
                healthy |= C.MAV_SYS_STATUS_SENSOR_GPS
            if e.attitude_ok and e.position_ok:
                healthy |= C.MAV_SYS_STATUS_AHRS
        if s.battery_remaining >= self.ap.params["BAT_CRIT_THR"]:
            healthy |= C.MAV_SYS_STATUS_SENSOR_BATTERY
        if self.ap.commander.geofence.check(self.ap.clock.sim_s) is None:
            healthy |= C.MAV_SYS_STATUS_GEOFENCE
        if self.ap.commander.prearm_failure() is None and not self.ap.calibration.busy:   # calibrating: not armable
            healthy |= C.MAV_SYS_STATUS_PREARM_CHECK
        if self.ap.commander.manual_fresh(self.ap.clock.wall()):
            healthy |= C.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        return healthy

    def sys_status(self):
        s = self.ap.state
        present = SENSOR_BITS
        if self.ap.commander.manual_last_wall is not None:    # a joystick (MANUAL_CONTROL) is the RC
            present |= C.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        return C.MAVLink_sys_status_message(
            present, present, self.sensor_health(), int(self.ap.load * 1000),
            int(s.battery_voltage_v * 1000), int(s.battery_current_a * 100), int(round(s.battery_remaining * 100)),
            0, min(self.ap.bad_frames(), 0xFFFF), 0, 0, 0, 0, 0, 0, 0)     # counters saturate, as PX4's

    def _relative_alt_m(self, geo):
        """Height above home (above the estimator's origin before there is a home)."""
        home = self.ap.state.home
        return geo[2] - home.alt_m if home else -self.ap.est.pos[2]

    def extended_sys_state(self):
        return C.MAVLink_extended_sys_state_message(C.MAV_VTOL_STATE_UNDEFINED, self.ap.state.landed_state)

    def global_position_int(self):
        e = self.ap.est
        geo = e.geodetic()
        if geo is None:
            return None
        rel = self._relative_alt_m(geo)
        hdg = int(round(math.degrees(e.euler[2]) % 360 * 100)) % 36000
        return C.MAVLink_global_position_int_message(
            self.ap.clock.boot_ms, int(round(geo[0] * 1e7)), int(round(geo[1] * 1e7)), int(round(geo[2] * 1000)),
            int(round(rel * 1000)), *(_clamp16(v * 100) for v in e.vel), hdg)

    def local_position_ned(self):
        e = self.ap.est
        if e.frame is None:
            return None
        return C.MAVLink_local_position_ned_message(self.ap.clock.boot_ms, *e.pos, *e.vel)

    def attitude(self):
        e = self.ap.est
        return C.MAVLink_attitude_message(self.ap.clock.boot_ms, *e.euler, *e.omega)

    def attitude_quaternion(self):
        e = self.ap.est
        return C.MAVLink_attitude_quaternion_message(self.ap.clock.boot_ms, *e.q, *e.omega, [0.0] * 4)

    def gps_raw_int(self):
        g = self.ap.last_gps
        if g is None or self.ap.state.gps_failure:
            return C.MAVLink_gps_raw_int_message(int(self.ap.clock.sim_s * 1e6), C.GPS_FIX_TYPE_NO_FIX,
                                                 0, 0, 0, 65535, 65535, 65535, 65535, 0)
        return C.MAVLink_gps_raw_int_message(int(self.ap.clock.sim_s * 1e6), g.fix_type, g.lat, g.lon, g.alt,
                                             g.eph, g.epv, g.vel, g.cog, g.satellites_visible)

    def vfr_hud(self):
        e = self.ap.est
        ground = math.hypot(e.vel[0], e.vel[1])
        geo = e.geodetic()
        alt = geo[2] if geo else 0.0
        return C.MAVLink_vfr_hud_message(ground, ground, int(math.degrees(e.euler[2]) % 360),
                                         int(round(self.ap.state.throttle * 100)), alt, -e.vel[2])

    def battery_status(self):
        s = self.ap.state
        cells = [65535] * 10
        cells[0] = min(int(s.battery_voltage_v * 1000), 65534)
        return C.MAVLink_battery_status_message(
            0, C.MAV_BATTERY_FUNCTION_ALL, C.MAV_BATTERY_TYPE_LIPO, 2500, cells, int(s.battery_current_a * 100),
            -1, -1, int(round(s.battery_remaining * 100)), 0, C.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)

    def orbit_execution_status(self):
        """The circle of POSCTL.ORBIT (centre, signed radius, altitude AMSL); nothing in other modes."""
        orbit, frame = self.ap.navigator.orbit, self.ap.est.frame
        if orbit is None or frame is None or self.ap.state.mode != "POSCTL.ORBIT":
            return None
        (north, east), radius, speed, down = orbit
        lat, lon, alt = frame.to_geodetic(north, east, down)
        return C.MAVLink_orbit_execution_status_message(
            int(self.ap.clock.sim_s * 1e6), math.copysign(radius, speed), C.MAV_FRAME_GLOBAL,
            int(round(lat * 1e7)), int(round(lon * 1e7)), alt)

    def home_position(self):
        h = self.ap.state.home
        if h is None:
            return None
        return C.MAVLink_home_position_message(
            int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)), int(round(h.alt_m * 1000)),
            *h.ned, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.ap.clock.sim_s * 1e6))

    def mission_current(self):
        nav = self.ap.navigator
        items = self.ap.missions.mission
        total = len(items) if items else 65535
        mode = 1 if self.ap.state.mode == "AUTO.MISSION" else 2 if items else 0
        return C.MAVLink_mission_current_message(nav.current_seq if items else 0, total, nav.mission_state, mode)

    def nav_controller_output(self):
        ctl = self.ap.controller
        sp = self.ap.navigator.setpoint
        e = self.ap.est
        wp_dist = 0
        bearing = 0
        if sp.target_ned is not None:
            dn, de = sp.target_ned[0] - e.pos[0], sp.target_ned[1] - e.pos[1]
            wp_dist = min(int(math.hypot(dn, de)), 65535)
            bearing = int(math.degrees(math.atan2(de, dn)))
        roll, pitch, yaw = e.euler
        return C.MAVLink_nav_controller_output_message(math.degrees(roll), math.degrees(pitch), int(math.degrees(yaw)),
                                                       bearing, wp_dist, 0.0, 0.0, getattr(ctl, "cross_track_m", 0.0))

    def system_time(self):
        return C.MAVLink_system_time_message(int(time.time() * 1e6), self.ap.clock.boot_ms)

    def autopilot_version(self):
        uid = 0x5A17_0000_0000_0000 | self.ap.state.sysid
        return C.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 1, list(self.git_hash8), [0] * 8, [0] * 8, 0x1209, 0x5A17, uid,
            list(uid.to_bytes(8, "little")) + [0] * 10)

    # --- the estimator, sensors and controller as PX4 streams them --------------------------------
    def altitude(self):
        e = self.ap.est
        geo = e.geodetic()
        if geo is None:
            return None
        relative = self._relative_alt_m(geo)
        # No terrain data and no range finder: terrain and bottom clearance unknown (NaN, as PX4's).
        return C.MAVLink_altitude_message(int(self.ap.clock.sim_s * 1e6), e.baro_alt_m, geo[2], -e.pos[2],
                                          relative, math.nan, math.nan)

    def attitude_target(self):
        """The helicopter's shaped attitude target, body-rate set-point and collective (as thrust)."""
        target = getattr(self.ap.controller, "attitude_target", None)
        if target is None:
            return None
        q, rates, thrust = target()
        return C.MAVLink_attitude_target_message(self.ap.clock.boot_ms, 0, q, *rates, thrust)

    def rc_channels(self):
        """No RC receiver (COM_RC_IN_MODE 1: the joystick is MANUAL_CONTROL): no channels, RSSI unknown."""
        return C.MAVLink_rc_channels_message(self.ap.clock.boot_ms, 0, *([65535] * 18), 255)

    def estimator_status(self):
        e = self.ap.est
        flags = 0
        if e.attitude_ok:
            flags |= C.ESTIMATOR_ATTITUDE
        if e.frame is not None and e.position_ok:
            flags |= (C.ESTIMATOR_VELOCITY_HORIZ | C.ESTIMATOR_VELOCITY_VERT | C.ESTIMATOR_POS_HORIZ_REL |
                      C.ESTIMATOR_POS_HORIZ_ABS | C.ESTIMATOR_POS_VERT_ABS | C.ESTIMATOR_PRED_POS_HORIZ_REL |
                      C.ESTIMATOR_PRED_POS_HORIZ_ABS)
        if e.gps_rejected_since is not None:
            flags |= C.ESTIMATOR_GPS_GLITCH
        gate = max(self.ap.params["EKF2_GPS_P_GATE"], 1e-3)
        # Test ratios are innovations over their gate; the GPS gate's state is what this filter keeps.
        pos_ratio = 1.0 if e.gps_rejected_since is not None else min(e.eph_m / gate, 1.0) if e.gps_fix else 0.0
        return C.MAVLink_estimator_status_message(int(self.ap.clock.sim_s * 1e6), flags, 0.0, pos_ratio, 0.0,
                                                  0.0, 0.0, 0.0, min(e.eph_m, 1e4), min(e.epv_m, 1e4))

    def vibration(self):
        """Accelerometer vibration [m/s^2]: the last sample's departure from the specific force the
        GPS-smoothed acceleration explains (less gravity, in body axes). No clipping is simulated."""
        e = self.ap.est
        f_ned = [e.kin_accel[0], e.kin_accel[1], e.kin_accel[2] - 9.80665]
        expected = _ned_to_body(e.q, f_ned)
        return C.MAVLink_vibration_message(int(self.ap.clock.sim_s * 1e6),
                                           *(abs(float(e.sample[i]) - expected[i]) for i in range(3)), 0, 0, 0)

    def highres_imu(self):
        """The last IMU/magnetometer/barometer sample (FRD body axes, SI; pressure in hPa)."""
        x = [float(v) for v in self.ap.est.sample[:12]]
        return C.MAVLink_highres_imu_message(int(self.ap.clock.sim_s * 1e6), *x[0:9], x[9], 0.0, x[10], x[11],
                                             HIGHRES_IMU_FIELDS, 0)

    # --- standard modes (MAVLink's mode microservice) and the protocol version ---------------------
    def _mode_list(self):
        return list(self.ap.allowed_modes())

    def standard_mode(self, name):
        table = ROVER_STANDARD_MODES if self.ap.kind == "rover" else STANDARD_MODES
        return table.get(name, 0)

    def available_modes(self, index):
        """AVAILABLE_MODES for mode `index` (1-based), or None if there is no such mode."""
        names = self._mode_list()
        if not 1 <= index <= len(names):
            return None
        name = names[index - 1]
        standard = self.standard_mode(name)
        props = MODE_PROPERTY_NOT_USER_SELECTABLE if name in NOT_USER_SELECTABLE else 0
        label = "" if standard else MODE_NAMES.get(name, name.split(".")[-1].title())
        return available_modes(len(names), index, standard, modes.encode(name), props, label)

    def current_mode(self):
        mode = self.ap.state.mode
        return current_mode(self.standard_mode(mode), modes.encode(mode), modes.encode(mode))

    def available_modes_monitor(self):
        return available_modes_monitor(0)        # the set of modes never changes while running

    def protocol_version(self):
        return protocol_version(200, 100, 200, MAVLINK_SPEC_HASH8, [0] * 8)


HIGHRES_IMU_FIELDS = 0x1FFF & ~0x0400             # all but diff_pressure (no airspeed sensor)
# The first 8 bytes of the message definition's git hash are not known to pymavlink; zeros say so.
MAVLINK_SPEC_HASH8 = [0] * 8
_GIT_HASH8 = None


def git_hash8():
    """flight_custom_version: the project's commit, its first 16 hex digits as PX4 packs them (a little-
    endian uint64, which QGC prints back to front). From `git rev-parse HEAD`, else the GIT_COMMIT file
    beside the package, else zeros: start-up never fails over it."""
    global _GIT_HASH8
    if _GIT_HASH8 is None:
        _GIT_HASH8 = _read_git_hash8()
    return _GIT_HASH8


def _read_git_hash8():
    here = os.path.dirname(os.path.abspath(__file__))
    text = ""
    try:
        text = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                              timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    if len(text) < 16:
        try:
            with open(os.path.join(here, "GIT_COMMIT")) as f:
                text = f.read().strip()
        except OSError:
            text = ""
    try:
        return tuple(int(text[:16], 16).to_bytes(8, "little"))
    except ValueError:
        return (0,) * 8


def _ned_to_body(q, v):
    """Rotate an NED vector into body axes by the attitude quaternion (w, x, y, z) body-to-NED."""
    w, x, y, z = q
    r = ((1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)),
         (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)),
         (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)))
    return [r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2] for i in range(3)]


def _clamp16(v):
    return max(-32767, min(32767, int(round(v))))
