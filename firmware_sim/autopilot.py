"""The autopilot process: one per vehicle. It owns no physics: it reads sensors over the plant link,
estimates, runs guidance and control, writes actuators back, and serves every GCS-facing MAVLink
microservice on its links. Single-threaded: one poll loop, so no locks and a deterministic order.
"""
import math
from collections import deque
import select
import time

from pymavlink.dialects.v20 import common as mavlink

from geodesy import distance_m

from . import modes
from .clock import Clock
from .commander import Commander
from .commands import CommandService
from .estimator import Estimator
from .links import Framer, TcpServerLink, UdpLink, all_peers
from .mission import MissionItem, MissionService
from .navigator import Navigator
from .params import ParamService, ParamStore
from .plant_link import PlantLink
from .state import VehicleState
from .signing import Signing
from .streams import Telemetry

C = mavlink
PLANT_LOST_AFTER_S = 1.0          # wall clock without HIL_SENSOR (the simulator is a wall-clock peer)
STATUSTEXT_CHUNK = 50
BATTERY_FAULT_REMAINING = 0.12     # what an injected "wrong" battery monitor reports


def vehicle_profile(kind):
    """The vehicle's data and loops: PARAMS, MAV_TYPE, validate_item, make_controller, guidance."""
    if kind == "rover":
        from . import rover
        return rover
    if kind == "heli":
        from . import heli
        return heli
    raise ValueError(f"unknown vehicle kind {kind!r}: 'rover' or 'heli'")


class Autopilot:
    def __init__(self, kind, sysid, plant_addr, gcs_remote, gcs_local, offboard_remote, offboard_local,
                 tcp_addr, param_file=None, log=print):
        self.kind = kind
        self.profile = vehicle_profile(kind)
        self.log = log
        self.clock = Clock()
        self.params = ParamStore(self.profile.PARAMS, param_file, log)
        self.param_service = ParamService(self.params)
        self.state = VehicleState(kind, sysid, self.profile.MAV_TYPE)
        self.est = Estimator(self.params)
        self.missions = MissionService(self.clock, self.profile.validate_item, self.validate_plan,
                                       self._mission_changed, self._set_current, self._mission_current,
                                       self.statustext)
        self.controller = self.profile.make_controller(self.params)
        self.guidance = self.profile.make_guidance(self.est, self.params, self.controller, self.clock)
        self.navigator = Navigator(self.state, self.est, self.params, self.missions, self.clock, self,
                                   self.guidance)
        self.commander = Commander(self.state, self.est, self.params, self.navigator, self.missions,
                                   self.clock, self, self.allowed_modes())
        self.telemetry = Telemetry(self)
        self.commands = CommandService(self)
        self.plant = PlantLink(*plant_addr, sysid, log)
        self.signing = Signing(f"{param_file}.signing" if param_file else None, log)
        self.framer = Framer(sysid, self.signing)
        self.links = [UdpLink("gcs", gcs_local, gcs_remote, self.framer),
                      UdpLink("offboard", offboard_local, offboard_remote, self.framer)]
        self.tcp = TcpServerLink("tcp", tcp_addr, self.framer)
        # poll(2) directly: at 400 Hz the selectors module's bookkeeping costs more than the wait itself.
        self.poller = select.poll()
        self.watched = {}            # fd -> ("plant" | "udp" | "accept" | "tcp", link)
        for link in self.links:
            self._watch(link.sock, "udp", link)
        self._watch(self.tcp.server, "accept", None)
        self.pending_gps = None
        self.last_gps = None
        self.last_truth = None
        self.setpoint = None        # the navigator's latest, held between its runs
        self.last_sensor_t = None
        self.load = 0.0
        self.plant_lost_reported = False
        self.running = True
        self.autostart = False
        self.battery_fault = False       # MAV_CMD_INJECT_FAILURE on the battery monitor
        self.landing_fixes = deque()     # (sim time, target NED) of the last LANDING_TARGETs
        self.statustext_id = 0
        self.steps = 0

    def attach_tap(self, tap):
        """Give every link a copy function for recording: tap(link_name, direction, raw_bytes)."""
        for link in (*self.links, self.tcp, self.plant):
            link.tap = tap

    def allowed_modes(self):
        return modes.ROVER_MODES if self.kind == "rover" else modes.HELI_MODES

    def vehicle_commands(self, service):
        if self.kind != "heli":
            return {}
        from .heli.commands import heli_commands
        return heli_commands(self, service)

    # --- events used by the services ------------------------------------------------------------------
    def broadcast(self, msg):
        data = self.framer.frame(msg)
        for link in self.links:
            link.broadcast_bytes(data)
        self.tcp.broadcast_bytes(data)

    def bad_frames(self):
        return sum(l.bad_frames for l in self.links) + self.tcp.bad_frames

    def statustext(self, text, severity=6):
        self.log(f"[{self.kind}{self.state.sysid}] {text}")
        chunks = [text[i:i + STATUSTEXT_CHUNK] for i in range(0, len(text), STATUSTEXT_CHUNK)] or [""]
        if len(chunks) > 1:
            self.statustext_id = self.statustext_id % 65535 + 1   # one id per long text
        text_id = self.statustext_id if len(chunks) > 1 else 0
        for n, chunk in enumerate(chunks):
            self.broadcast(C.MAVLink_statustext_message(severity, chunk.encode(), text_id, n))

    def mode_changed(self):
        self.broadcast(self.telemetry.heartbeat())      # at once: QGC and MAVSDK watch for it

    def arming_changed(self):
        self.broadcast(self.telemetry.heartbeat())
        self.statustext("Armed" if self.state.armed else "Disarmed", 6)

    def home_changed(self):
        msg = self.telemetry.home_position()
        if msg:
            self.broadcast(msg)

    def switch_mode(self, name):
        reason = self.commander.set_mode(name)
        if reason:
            self.statustext(reason, 4)

    def request_disarm(self, why):
        self.statustext(f"Auto-disarm: {why}", 6)
        reason = self.commander.disarm()
        if reason:
            self.statustext(reason, 4)

    def item_reached(self, seq):
        self.broadcast(C.MAVLink_mission_item_reached_message(seq))

    def current_changed(self):
        self.broadcast(self._mission_current())

    def set_home(self, item):
        if item is None:
            self.commander.set_home_here()
        else:
            self.commander.set_home(item.lat_deg, item.lon_deg, item.z)

    def _mission_changed(self, mission_type):
        if mission_type == C.MAV_MISSION_TYPE_MISSION:
            self.navigator.mission_changed()

    def _set_current(self, seq):
        return self.navigator.set_current(seq)

    def _mission_current(self):
        return self.telemetry.mission_current()

    def validate_plan(self, mission_type, items):
        """Whole-plan checks at the end of an upload: (MAV_MISSION_RESULT, reason) or None."""
        if mission_type != C.MAV_MISSION_TYPE_MISSION:
            return None
        home = self.state.home
        if home is None:
            return None
        first_max, between_max = self.params["MIS_DIST_1WP"], self.params["MIS_DIST_WPS"]
        prev = (home.lat_deg, home.lon_deg)
        first = True
        for item in items:
            if not item.is_global or (item.x == 0 and item.y == 0) or item.command >= 176:
                continue
            here = (item.lat_deg, item.lon_deg)
            dist = distance_m(*prev, *here)
            limit = first_max if first else between_max
            if limit > 0 and dist > limit:
                which = "first waypoint" if first else f"item {item.seq}"
                return C.MAV_MISSION_DENIED, f"{which} is {dist:.0f} m away (limit {limit:.0f} m)"
            prev, first = here, False
        return None

    def load_plan(self, plan):
        """Store a plan read from a file (the same checks as an upload)."""
        items = []
        for seq, it in enumerate(plan.items):
            is_global = it.frame in (0, 3, 5, 6)
            x = round(it.lat_deg * 1e7) if is_global and math.isfinite(it.lat_deg) else 0
            y = round(it.lon_deg * 1e7) if is_global and math.isfinite(it.lon_deg) else 0
            alt = it.alt_m if math.isfinite(it.alt_m) else 0.0
            p = [v if math.isfinite(v) else 0.0 for v in it.params[:4]]
            item = MissionItem(seq, it.frame, it.command, int(seq == 0), int(it.autocontinue), *p, x, y, alt)
            problem = self.profile.validate_item(item)
            if problem is not None:
                raise ValueError(f"mission item {seq} (command {it.command}) refused: result {problem}")
            items.append(item)
        self.missions.lists[C.MAV_MISSION_TYPE_MISSION] = items
        self.navigator.mission_changed()

    # --- GCS messages ---------------------------------------------------------------------------------
    def _for_us(self, msg):
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.state.sysid):
            return False
        tc = getattr(msg, "target_component", None)
        return tc is None or tc in (0, 1)

    def handle_gcs(self, peer, msg):
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == C.MAV_TYPE_GCS:
                self.commander.gcs_last_wall = self.clock.wall()
            return
        if not self._for_us(msg):
            return
        if kind.startswith("PARAM_"):
            self.param_service.handle(msg, peer.send, self.broadcast)
        elif kind.startswith("MISSION_"):
            self.missions.handle(msg, peer, peer.send)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.commands.handle(msg, peer.send)
        elif kind == "SET_MODE":
            self._set_mode_message(msg)
        elif kind == "FOLLOW_TARGET":
            self._follow_target(msg)
        elif kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
            self._offboard_setpoint(msg)
        elif kind == "MANUAL_CONTROL":
            self.navigator.manual = (max(-1.0, min(1.0, msg.x / 1000.0)), max(-1.0, min(1.0, msg.r / 1000.0)))
        elif kind == "PING":
            if msg.target_system == 0:
                peer.send(C.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                peer.send(C.MAVLink_timesync_message(int(self.clock.sim_s * 1e9), msg.ts1))
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(msg, peer)
        elif kind == "LANDING_TARGET":
            self._landing_target(msg)
        elif kind == "SETUP_SIGNING":
            self._setup_signing(msg)

    def _serve(self, peer, msg):
        """One GCS message. Whatever a message does wrong, the autopilot keeps flying and says so."""
        try:
            self.handle_gcs(peer, msg)
        except Exception as exc:        # noqa: BLE001  (a bug must not take the vehicle down)
            self.statustext(f"Error handling {msg.get_type()}: {type(exc).__name__}: {exc}", 3)

    def _set_mode_message(self, msg):
        if msg.target_system != self.state.sysid:
            return
        if not msg.base_mode & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.statustext("Mode change denied: only PX4 custom modes are supported", 4)
            return
        reason = self.commander.set_mode(modes.decode_custom_mode(msg.custom_mode))
        if reason:
            self.statustext(reason, 4)

    def _follow_target(self, msg):
        if self.est.frame is None or not (msg.est_capabilities & 1):
            return
        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            return
        ned = self.est.frame.to_ned(lat, lon, alt)
        vel = tuple(v if math.isfinite(v) else 0.0 for v in msg.vel) if msg.est_capabilities & 2 else (0.0, 0.0, 0.0)
        self.navigator.follow_target = (tuple(ned), vel, self.clock.wall())

    def _offboard_setpoint(self, msg):
        """Position or velocity setpoints (type_mask bits: 1-3 ignore position, 4-6 ignore velocity)."""
        mask = msg.type_mask
        use_pos = not mask & 0b111
        use_vel = not mask & 0b111000
        yaw = msg.yaw if not mask & (1 << 10) and math.isfinite(msg.yaw) else None
        if msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
            if self.est.frame is None:
                return
            alt = msg.alt + (self.state.home.alt_m if self.state.home and msg.coordinate_frame in
                             (C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) else 0.0)
            pos = self.est.frame.to_ned(msg.lat_int * 1e-7, msg.lon_int * 1e-7, alt) if use_pos else None
        else:
            if msg.coordinate_frame not in (C.MAV_FRAME_LOCAL_NED, C.MAV_FRAME_LOCAL_OFFSET_NED):
                return
            pos = (msg.x, msg.y, msg.z) if use_pos else None
            if pos is not None and msg.coordinate_frame == C.MAV_FRAME_LOCAL_OFFSET_NED:
                pos = tuple(self.est.pos[i] + pos[i] for i in range(3))
        values = (pos or ()) + ((msg.vx, msg.vy, msg.vz) if use_vel else ())
        if not all(math.isfinite(v) for v in values) or not (use_pos or use_vel):
            return
        vel = (msg.vx, msg.vy, msg.vz) if use_vel else None
        self.navigator.offboard = ("position", tuple(pos), vel, yaw) if use_pos else ("velocity", vel, None, yaw)
        self.commander.offboard_last_wall = self.clock.wall()

    def _setup_signing(self, msg):
        if msg.target_system != self.state.sysid:
            return
        text = self.signing.setup(msg.secret_key, msg.initial_timestamp)
        self.signing.configure(self.framer.mav, outgoing=True)
        for peer in all_peers(self.links, self.tcp):
            self.signing.configure(peer.parser)
        self.statustext(text, 5)

    def _landing_target(self, msg):
        """LANDING_TARGET with a position: absolute local NED, or relative (NED offset / body FRD)."""
        if not getattr(msg, "position_valid", 0) or self.est.frame is None:
            return
        x, y, z = msg.x, msg.y, msg.z
        if not all(math.isfinite(v) for v in (x, y, z)):
            return
        # A relative fix is from when the picture was taken: add it to where the vehicle was then.
        taken_s = msg.time_usec * 1e-6 if 0 < msg.time_usec * 1e-6 <= self.clock.sim_s else self.clock.sim_s
        pos = self.est._state_at(taken_s)[0]
        if msg.frame == C.MAV_FRAME_LOCAL_NED:
            ned = (x, y, z)
        elif msg.frame == C.MAV_FRAME_LOCAL_OFFSET_NED:
            ned = (pos[0] + x, pos[1] + y, pos[2] + z)
        elif msg.frame in (C.MAV_FRAME_BODY_FRD, C.MAV_FRAME_BODY_NED, C.MAV_FRAME_LOCAL_FRD):
            yaw = self.est.euler[2]
            cy, sy = math.cos(yaw), math.sin(yaw)
            ned = (pos[0] + cy * x - sy * y, pos[1] + sy * x + cy * y, pos[2] + z)
        else:
            return
        now = self.clock.sim_s
        fixes = self.landing_fixes
        fixes.append((now, ned))
        while fixes and now - fixes[0][0] > 0.6:
            fixes.popleft()
        self.navigator.landing_target = (ned, now, _trend(fixes))

    def _ftp_nak(self, msg, peer):
        """No MAVLink FTP server: NAK at once so MAVProxy falls back to the parameter protocol.
        Closing sessions (opcodes 1, 2) is acknowledged: there is nothing to close."""
        payload = bytes(msg.payload)
        seq = int.from_bytes(payload[0:2], "little")
        opcode = payload[3] if len(payload) > 3 else 0
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        reply[2] = payload[2] if len(payload) > 2 else 0
        if opcode in (1, 2):                          # TerminateSession, ResetSessions -> ACK
            reply[3], reply[5] = 128, opcode
        else:                                         # FileNotFound for opens, else UnknownCommand
            reply[3], reply[4], reply[5], reply[12] = 129, 1, opcode, 10 if opcode in (4, 5) else 7
        peer.send(C.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                           list(reply)))

    # --- plant link ---------------------------------------------------------------------------------------
    def handle_plant(self):
        for msg in self.plant.receive():
            msg_id = msg.get_msgId()
            if msg_id == C.MAVLINK_MSG_ID_HIL_SENSOR:      # the common case first: every cycle
                self.step(msg)
            elif msg_id == C.MAVLINK_MSG_ID_HIL_GPS:
                self.pending_gps = msg
                self.last_gps = msg
            elif msg_id == C.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                self.last_truth = msg
            elif msg_id == C.MAVLINK_MSG_ID_BATTERY_STATUS:
                self._battery(msg)
            elif msg_id == C.MAVLINK_MSG_ID_LANDING_TARGET:     # the simulated downward camera
                self._landing_target(msg)

    def _battery(self, msg):
        s = self.state
        s.battery_voltage_v = msg.voltages[0] / 1000.0 if msg.voltages[0] != 65535 else s.battery_voltage_v
        s.battery_current_a = msg.current_battery / 100.0 if msg.current_battery >= 0 else 0.0
        if msg.battery_remaining >= 0:
            s.battery_remaining = msg.battery_remaining / 100.0
        if self.battery_fault:
            s.battery_remaining = min(s.battery_remaining, BATTERY_FAULT_REMAINING)

    def step(self, sensor):
        """One control cycle, run for each HIL_SENSOR: estimate, command, actuate, report."""
        started = time.perf_counter()
        now_s = sensor.time_usec * 1e-6
        dt = 0.01 if self.last_sensor_t is None else max(now_s - self.last_sensor_t, 1e-4)
        self.last_sensor_t = now_s
        self.clock.advance(sensor.time_usec)
        self.steps += 1
        if not self.state.plant_ok:
            self.state.plant_ok = True
            if self.plant_lost_reported:
                self.statustext("Simulator link restored", 5)
                self.plant_lost_reported = False
        wants_truth = bool(self.params["SITL_EST_TRUTH"])
        if wants_truth != self.plant.truth_every_cycle:
            self.plant.want_truth_every_cycle(wants_truth, dt)
        self.est.update(sensor, self.pending_gps, self.last_truth, self.clock.sim_s)
        self.pending_gps = None
        if self.state.home is None:
            self.commander.ensure_home()
        if self.state.armed:
            self.commander.check_failsafes()
        if self.autostart:
            self._autostart()
        if self.setpoint is None or not self.state.armed or self.controller.wants_setpoint():
            self.setpoint = self.navigator.update()
        controls = self.controller.update(self.setpoint, self.est, dt)
        self.state.throttle = sum(controls[:4]) / 4 if self.kind == "rover" else (controls[3] + 1) / 2
        self.plant.send_actuators(sensor.time_usec, controls, self.state.armed)
        self.telemetry.tick()
        self.load = 0.98 * self.load + 0.02 * min((time.perf_counter() - started) / dt, 1.0)

    def _autostart(self):
        """--autostart: arm and start the stored mission as soon as the vehicle is ready (sim time)."""
        if self.commander.prearm_failure() is None and self.state.home is not None:
            self.commander.set_mode("AUTO.MISSION")
            if self.commander.arm() is None:
                self.autostart = False

    def _check_plant(self):
        now = self.clock.wall()
        if not self.plant.connected:
            if self.plant.try_connect(now):
                self._watch(self.plant.sock, "plant", None)
            lost = True
        else:
            lost = self.clock.last_sim_wall is not None and now - self.clock.last_sim_wall > PLANT_LOST_AFTER_S
        if lost and self.state.plant_ok:
            self.state.plant_ok = False
            if self.plant.connected_once and not self.plant_lost_reported:
                self.plant_lost_reported = True
                self.statustext("Simulator link lost: actuators off, sensors unhealthy", 2)

    # --- main loop -------------------------------------------------------------------------------------
    def run(self):
        last_housekeeping = 0.0
        while self.running:
            for fd, _ in self.poller.poll(50):
                what, link = self.watched.get(fd, (None, None))
                if what is None:
                    self.poller.unregister(fd)
                elif what == "plant":
                    if self.plant.connected:
                        self.handle_plant()
                    if not self.plant.connected:
                        self._unwatch(fd)
                elif what == "udp":
                    for peer, msg in link.receive():
                        self._serve(peer, msg)
                elif what == "accept":
                    conn = self.tcp.accept()
                    if conn:
                        self._watch(conn, "tcp", conn)
                elif what == "tcp":
                    for peer, msg in self.tcp.receive_from(link):
                        self._serve(peer, msg)
                    if link not in self.tcp.clients:
                        self._unwatch(fd)
            now = time.monotonic()
            if now - last_housekeeping > 0.05:
                last_housekeeping = now
                self._check_plant()
                self.missions.tick()
                self.telemetry.heartbeat_floor()
        self.close()

    def _watch(self, sock, what, link):
        self.poller.register(sock.fileno(), select.POLLIN)
        self.watched[sock.fileno()] = (what, link)

    def _unwatch(self, fd):
        """By number: the socket may be closed already (its fd must leave the poll set all the same)."""
        if self.watched.pop(fd, None) is not None:
            self.poller.unregister(fd)

    def stop(self, *_):
        self.running = False

    def close(self):
        self.plant.close("autopilot stopping")
        for link in self.links:
            link.close()
        self.tcp.close()


def _trend(fixes):
    """Least-squares velocity of timed NED fixes (zero until they span 0.2 s)."""
    if len(fixes) < 3 or fixes[-1][0] - fixes[0][0] < 0.2:
        return (0.0, 0.0, 0.0)
    t0 = fixes[0][0]
    ts = [t - t0 for t, _ in fixes]
    mean_t = sum(ts) / len(ts)
    var = sum((t - mean_t) ** 2 for t in ts)
    vel = []
    for axis in range(3):
        vals = [p[axis] for _, p in fixes]
        mean_v = sum(vals) / len(vals)
        vel.append(sum((t - mean_t) * (v - mean_v) for t, v in zip(ts, vals)) / var)
    return tuple(vel)
