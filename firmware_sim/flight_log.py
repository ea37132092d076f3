"""The onboard flight log (PX4's logger): one ULog file per flight, from arming to disarming
(SDLOG_MODE 0; -1 turns logging off), in `<param_file>.logs/<n>.ulg`, the newest KEEP_LOGS kept.

What is logged is the vehicle's own view, under PX4's topic and field names so Flight Review and
PlotJuggler plot it as a PX4 log: the estimate (vehicle_attitude, vehicle_angular_velocity,
vehicle_local_position, vehicle_global_position), the GPS (vehicle_gps_position, PX4 1.14's sensor_gps
fields), the battery, vehicle_status (arming_state, nav_state), the navigator's
vehicle_local_position_setpoint and the controls (actuator_outputs: our normalized -1..1 or 0..1
outputs, not PWM). Parameters go in as initial values and as changes, STATUSTEXTs as LOGGING.

Timestamps are the autopilot's simulated microseconds, so a lockstep run's log is the same for a
seed; only INFO holds the wall-clock date. The file is flushed every FLUSH_PERIOD_S of wall time
(at --speedup max a simulated second passes in milliseconds) and at disarm or stop: a crash leaves a
log readable up to its last flushed block.
"""
import math
import os
import re
import time

from .params import INT32
from .ulog import ULogWriter

KEEP_LOGS = 20
FLUSH_PERIOD_S = 1.0
# The rates: the log is written inside the flight loop, and at 20 Hz it cost a UGV at --speedup max a
# fifth of its speed; 10 Hz still shows every manoeuvre of these vehicles in Flight Review.
FAST_PERIOD_S = 0.1        # 10 Hz: attitude, angular velocity, local position
MEDIUM_PERIOD_S = 0.2      # 5 Hz: the setpoint, the outputs
SLOW_PERIOD_S = 0.5        # 2 Hz: global position, GPS, battery
STATUS_PERIOD_S = 1.0      # vehicle_status, and at once on arming and mode changes
ACTUATOR_OUTPUTS = 16
NAN = math.nan
LOG_NAME = re.compile(r"^(\d+)\.ulg$")
SW_VERSION = "coopsitl 0.1.0"

# PX4's vehicle_status.nav_state for each of our modes, and its arming_state values.
NAV_STATE = {"MANUAL": 0, "POSCTL": 2, "AUTO.MISSION": 3, "AUTO.LOITER": 4, "AUTO.RTL": 5, "OFFBOARD": 14,
             "AUTO.TAKEOFF": 17, "AUTO.LAND": 18, "AUTO.FOLLOW_TARGET": 19, "AUTO.PRECLAND": 20}
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
VEHICLE_TYPE = {"heli": 1, "rover": 3}          # PX4: rotary wing, rover

TOPICS = {
    "vehicle_attitude": [("float[4]", "q")],
    "vehicle_angular_velocity": [("float[3]", "xyz")],
    "vehicle_local_position": [
        ("float", "x"), ("float", "y"), ("float", "z"), ("float", "vx"), ("float", "vy"), ("float", "vz"),
        ("float", "heading"), ("double", "ref_lat"), ("double", "ref_lon"), ("float", "ref_alt"),
        ("float", "eph"), ("float", "epv"), ("bool", "xy_valid"), ("bool", "z_valid"),
        ("bool", "v_xy_valid"), ("bool", "v_z_valid")],
    "vehicle_local_position_setpoint": [
        ("float", "x"), ("float", "y"), ("float", "z"), ("float", "yaw"),
        ("float", "vx"), ("float", "vy"), ("float", "vz")],
    "actuator_outputs": [("uint32_t", "noutputs"), (f"float[{ACTUATOR_OUTPUTS}]", "output")],
    "vehicle_global_position": [("double", "lat"), ("double", "lon"), ("float", "alt"),
                                ("float", "eph"), ("float", "epv")],
    "vehicle_gps_position": [
        ("double", "latitude_deg"), ("double", "longitude_deg"), ("double", "altitude_msl_m"),
        ("float", "eph"), ("float", "epv"), ("float", "vel_m_s"), ("float", "vel_n_m_s"),
        ("float", "vel_e_m_s"), ("float", "vel_d_m_s"), ("float", "cog_rad"),
        ("uint8_t", "fix_type"), ("uint8_t", "satellites_used")],
    "battery_status": [("float", "voltage_v"), ("float", "current_a"), ("float", "remaining"),
                       ("bool", "connected")],
    "vehicle_status": [("uint8_t", "arming_state"), ("uint8_t", "nav_state"), ("uint8_t", "vehicle_type"),
                       ("bool", "failsafe"), ("uint8_t", "system_id")],
}


class LogStore:
    """The numbered .ulg files of one vehicle, oldest first."""

    def __init__(self, directory):
        self.directory = directory

    def numbers(self):
        try:
            names = os.listdir(self.directory)
        except FileNotFoundError:
            return []
        return sorted(int(m.group(1)) for m in map(LOG_NAME.match, names) if m)

    def path(self, number):
        return os.path.join(self.directory, f"{number}.ulg")

    def paths(self):
        return [self.path(n) for n in self.numbers()]

    def new_path(self):
        os.makedirs(self.directory, exist_ok=True)
        numbers = self.numbers()
        return self.path(numbers[-1] + 1 if numbers else 1)

    def prune(self, keep, spare=None):
        """Delete all but the newest `keep` logs (never `spare`, the one being written)."""
        for path in self.paths()[:-keep]:
            if path != spare:
                os.remove(path)

    def erase(self, spare=None):
        for path in self.paths():
            if path != spare:
                os.remove(path)


class FlightLog:
    """Samples the autopilot `ap` into the current flight's ULog (see the module's docstring)."""

    def __init__(self, ap, directory):
        self.ap = ap
        self.store = LogStore(directory) if directory else None
        self.writer = None
        self.next_due_s = math.inf       # the outer layer calls sample() once the clock passes it
        self.next_fast_s = self.next_medium_s = self.next_slow_s = self.next_status_s = 0.0
        self.next_flush_wall = 0.0
        self.topics = {}
        self.problem_reported = False
        ap.params.listeners.append(self.parameter_changed)

    @property
    def writing(self):
        return self.writer is not None

    @property
    def current_path(self):
        return self.writer.path if self.writer else None

    # --- a flight's start and end -------------------------------------------------------------------
    def armed_changed(self, armed):
        if armed and self.store is not None and self.ap.params["SDLOG_MODE"] >= 0:
            self._guarded(self._start)
        elif not armed and self.writer:
            self.status_changed()
            self.close()

    def _start(self):
        ap = self.ap
        now_us = self._now_us()
        self.writer = w = ULogWriter(self.store.new_path(), now_us)
        w.info("char", "sys_name", "PX4")              # Flight Review and PlotJuggler expect a PX4 log
        w.info("char", "ver_hw", f"COOPSITL_{ap.kind.upper()}")
        w.info("char", "ver_sw", SW_VERSION)
        w.info("char", "sys_uuid", f"coopsitl-{ap.kind}-{ap.state.sysid}")
        w.info("char", "sys_toolchain", "python")
        w.info("uint64_t", "time_ref_utc_wall_s", int(time.time()))     # the wall date: only here
        w.info("char", "sys_mcu", "simulated")
        self.topics = {name: w.topic(name, fields) for name, fields in TOPICS.items()}
        for d in ap.params.defs:
            w.parameter(d.name, ap.params[d.name], d.kind == INT32)
        w.start_data()
        self.store.prune(KEEP_LOGS, spare=w.path)
        self.next_fast_s = self.next_medium_s = self.next_slow_s = self.next_status_s = ap.clock.sim_s
        self.next_flush_wall = time.monotonic() + FLUSH_PERIOD_S
        self.next_due_s = ap.clock.sim_s
        self.sample(ap.clock.sim_s)
        w.flush()

    def close(self):
        """At disarm and when the autopilot stops: the log is complete."""
        if self.writer:
            writer, self.writer, self.next_due_s = self.writer, None, math.inf
            try:
                writer.sync()
                writer.flush()
            except OSError as exc:
                self._report(exc)
            finally:
                writer.close()

    # --- what the autopilot tells us ------------------------------------------------------------------
    def status_changed(self):
        """Arming or mode changed: a vehicle_status at once."""
        if self.writer:
            self._guarded(self._status, self._now_us())

    def text(self, text, severity):
        if self.writer:
            self._guarded(self.writer.logging, severity, self._now_us(), text)

    def parameter_changed(self, name, value):
        if self.writer:
            d = self.ap.params.definition(name)
            self._guarded(self.writer.parameter, name, value, d.kind == INT32)

    # --- sampling ------------------------------------------------------------------------------------------
    def sample(self, now_s):
        """Whatever is due at now_s (simulated); the outer layer calls it when now_s >= next_due_s."""
        if self.writer is None:
            return
        now_us = int(now_s * 1e6)
        try:
            if now_s >= self.next_fast_s:
                self.next_fast_s = _next(self.next_fast_s, FAST_PERIOD_S, now_s)
                self._fast(now_us)
            if now_s >= self.next_medium_s:
                self.next_medium_s = _next(self.next_medium_s, MEDIUM_PERIOD_S, now_s)
                self._medium(now_us)
            if now_s >= self.next_slow_s:
                self.next_slow_s = _next(self.next_slow_s, SLOW_PERIOD_S, now_s)
                self._slow(now_us)
                if time.monotonic() >= self.next_flush_wall:
                    self.next_flush_wall = time.monotonic() + FLUSH_PERIOD_S
                    self.writer.flush()
            if now_s >= self.next_status_s:
                self._status(now_us)
        except OSError as exc:
            self._report(exc)
            self.close()
            return
        self.next_due_s = min(self.next_fast_s, self.next_medium_s, self.next_slow_s, self.next_status_s)

    def _fast(self, now_us):
        ap, t = self.ap, self.topics
        e = ap.est
        pos, vel = e.pos, e.vel
        t["vehicle_attitude"].write(now_us, *e.q)
        t["vehicle_angular_velocity"].write(now_us, *e.omega)
        frame = e.frame
        ref = frame.origin if frame is not None else (NAN, NAN, NAN)
        valid = frame is not None
        t["vehicle_local_position"].write(now_us, *pos, *vel, e.euler[2], *ref, e.eph_m, e.epv_m,
                                          valid and e.position_ok, valid, valid and e.position_ok, valid)

    def _medium(self, now_us):
        ap, t = self.ap, self.topics
        sp = ap.setpoint
        target = _axes(sp.target_ned if sp is not None else None)
        velocity = _axes(sp.velocity_ned if sp is not None else None)
        yaw = sp.yaw_rad if sp is not None and sp.yaw_rad is not None else NAN
        t["vehicle_local_position_setpoint"].write(now_us, *target, yaw, *velocity)
        controls = ap.controls
        n = min(len(controls), ACTUATOR_OUTPUTS)
        t["actuator_outputs"].write(now_us, n, *controls[:n], *_ZEROS[n:])

    def _slow(self, now_us):
        ap, t = self.ap, self.topics
        e, s = ap.est, ap.state
        geo = e.geodetic()
        if geo is not None:
            t["vehicle_global_position"].write(now_us, *geo, e.eph_m, e.epv_m)
        g = ap.last_gps
        if g is not None and not s.gps_failure:
            t["vehicle_gps_position"].write(
                now_us, g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3, g.eph * 0.01, g.epv * 0.01, g.vel * 0.01,
                g.vn * 0.01, g.ve * 0.01, g.vd * 0.01, math.radians(g.cog * 0.01), g.fix_type,
                min(g.satellites_visible, 255))
        t["battery_status"].write(now_us, s.battery_voltage_v, s.battery_current_a, s.battery_remaining, True)

    def _status(self, now_us):
        s = self.ap.state
        self.next_status_s = now_us * 1e-6 + STATUS_PERIOD_S
        self.topics["vehicle_status"].write(
            now_us, ARMING_STATE_ARMED if s.armed else ARMING_STATE_DISARMED, NAV_STATE.get(s.mode, 0),
            VEHICLE_TYPE.get(s.kind, 0), s.failsafe is not None, s.sysid)

    # --- failures: the vehicle flies on without its log, and says so once --------------------------------
    def _guarded(self, action, *args):
        try:
            action(*args)
        except OSError as exc:
            self._report(exc)
            self.close()

    def _report(self, exc):
        if not self.problem_reported:
            self.problem_reported = True
            self.ap.statustext(f"Logging failed: {exc}; flying on without a log", 4)

    def _now_us(self):
        return int(self.ap.clock.sim_s * 1e6)


def _next(due_s, period_s, now_s):
    """The next sample time on the period's grid (skipping what a long step passed)."""
    due_s += period_s
    return due_s if due_s > now_s else now_s + period_s


_ZEROS = (0.0,) * ACTUATOR_OUTPUTS


def _axes(vector):
    """A setpoint's three axes for the log: NaN where the setpoint leaves an axis free (None), as PX4's."""
    if vector is None:
        return (NAN, NAN, NAN)
    return tuple(NAN if v is None else v for v in vector)
