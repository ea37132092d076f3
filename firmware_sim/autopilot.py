"""The autopilot process: one per vehicle. It writes no physics: it estimates from its plant's sensors,
runs guidance and control, and serves every GCS-facing MAVLink microservice on its links. Its plant is
either hosted in this process (bridge/hosted.py, stepped by the compiled loop) or a simulator on the
PX4 simulator link (plant_link.py); cycles.py runs the control cycles for either. Single-threaded:
one poll loop, so no locks and a deterministic order.
"""
import math
from collections import deque
import select
import shutil
import tempfile
import time

from pymavlink.dialects.v20 import common as mavlink

from geodesy import distance_m

from . import modes
from .calibration import Calibration
from .clock import Clock
from .commander import Commander
from .commands import CommandService
from .component_metadata import METADATA_DIR, ComponentMetadata
from .cycles import HostedCycles, SimulatorCycles
from .estimator import Estimator
from .flight_log import FlightLog
from .ftp import FtpServer
from .links import Framer, TcpServerLink, UdpLink
from .log_service import LogService
from .mission import MissionItem, MissionService, check_coordinates
from .mission_store import MissionStore
from .navigator import Navigator
from .offboard import OffboardInput
from .params import ParamService, ParamStore
from .state import VehicleState
from .signing import Signing
from .streams import Telemetry

C = mavlink
STATUSTEXT_CHUNK = 50
LISTENED_RECHECK_S = 0.05
HOUSEKEEPING_BUSY_S = 0.05     # wall clock: plant (re)connection and loss, mission transfer retries
FAILSAFE_CHECK_PERIOD_S = 0.05  # simulated time
HOUSEKEEPING_IDLE_S = 0.25     # ... and the 1 Hz HEARTBEAT floor, when nothing else waits on it
PARAM_LIST_POLL_MS = 2.0       # wall clock: the wake-up while a parameter list is being sent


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
    def __init__(self, kind, sysid, plant, gcs_remote, gcs_local, offboard_remote, offboard_local,
                 tcp_addr, param_file=None, log=print):
        """plant: a hosted plant (bridge/hosted.py) or a PlantLink to a simulator (plant_link.py)."""
        self.kind = kind
        self.profile = vehicle_profile(kind)
        self.log = log
        self.clock = Clock()
        self.params = ParamStore(self.profile.PARAMS, param_file, log)
        self.param_service = ParamService(self.params)
        self.state = VehicleState(kind, sysid, self.profile.MAV_TYPE)
        # MAVLink FTP's sandbox beside the parameters (a temporary one without them), holding the
        # component metadata, which clients may read but not change.
        self.ftp_temp = None if param_file else tempfile.mkdtemp(prefix=f"coopsitl-ftp-{kind}{sysid}-")
        ftp_root = f"{param_file}.ftp" if param_file else self.ftp_temp
        self.ftp = FtpServer(ftp_root, read_only=(METADATA_DIR,))
        self.metadata = ComponentMetadata(self.ftp.root, self.params.defs, kind)
        self.flight_log = FlightLog(self, f"{param_file}.logs" if param_file else None)
        self.log_service = LogService(self.flight_log)
        self.controls = [0.0] * 16       # the outputs the loops wrote last (for the flight log)
        self.est = Estimator(self.params)
        self.missions = MissionService(self.clock, self.profile.validate_item, self.validate_plan,
                                       self._mission_changed, self._set_current, self._mission_current,
                                       self.statustext)
        self.controller = self.profile.make_controller(self.params)
        self.guidance = self.profile.make_guidance(self.est, self.params, self.controller, self.clock)
        self.navigator = Navigator(self.state, self.est, self.params, self.missions, self.clock, self,
                                   self.guidance)
        self.offboard_input = OffboardInput(self.est, self.state, self.clock, self.navigator.guide.can_fly)
        self.mission_store = MissionStore(f"{param_file}.missions.json" if param_file else None, log)
        self.commander = Commander(self.state, self.est, self.params, self.navigator, self.missions,
                                   self.clock, self, self.allowed_modes())
        self.telemetry = Telemetry(self)
        self.calibration = Calibration(self.clock, self.est, self.params, self.statustext, self._param_changed)
        self.commands = CommandService(self)
        self.signing = Signing(f"{param_file}.signing" if param_file else None, log)
        self.framer = Framer(sysid, self.signing)
        self.framer.on_saturated = self._saturated
        self.saturated_types = set()     # message types reported once for a field out of range
        self.links = [UdpLink("gcs", gcs_local, gcs_remote, self.framer),
                      UdpLink("offboard", offboard_local, offboard_remote, self.framer)]
        self.tcp = TcpServerLink("tcp", tcp_addr, self.framer)
        # poll(2) directly: at 400 Hz the selectors module's bookkeeping costs more than the wait itself.
        self.poller = select.poll()
        self.watched = {}            # fd -> callable() when it is readable
        for link in self.links:
            self.watch(link.sock.fileno(), lambda link=link: self._serve_udp(link))
        self.watch(self.tcp.server.fileno(), self._accept_tcp)
        self.last_gps = None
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
        self._listened, self._listened_at = False, -1.0
        self.client_watching = False     # a GCS client listens (not only a recorder): see listened()
        self.handler_failures = {}       # message type -> handlers that raised on it
        self.next_failsafe_check_s = 0.0
        self.recording = False           # a recorder's tap is attached (it listens to everything)
        self.plant = plant
        self.cycles = HostedCycles(self, plant) if getattr(plant, "hosted", False) else SimulatorCycles(self, plant)
        self._restore_missions()

    def attach_tap(self, tap):
        """Give every link a copy function for recording: tap(link_name, direction, raw_bytes)."""
        self.recording = True
        for link in (*self.links, self.tcp):
            link.tap = tap
        if not getattr(self.plant, "hosted", False):      # a hosted plant's link is recorded by the world
            self.plant.tap = tap

    def allowed_modes(self):
        return modes.ROVER_MODES if self.kind == "rover" else modes.HELI_MODES

    def vehicle_commands(self, service):
        if self.kind != "heli":
            return {}
        from .heli.commands import heli_commands
        return heli_commands(self, service)

    # --- events used by the services ------------------------------------------------------------------
    def listened(self) -> bool:
        """Whether a client is there (it has spoken lately, or a UDP default remote takes our
        HEARTBEATs) or a recorder is attached: else only the HEARTBEAT is sent (links.py). Looked at again every LISTENED_RECHECK_S of wall time (the
        streams ask every cycle)."""
        now = time.monotonic()
        if now - self._listened_at > LISTENED_RECHECK_S:
            self._listened_at = now
            self.client_watching = self.tcp.listened() or any(link.listened(now) for link in self.links)
            listened = self.recording or self.client_watching
            if listened and not self._listened:
                self.telemetry.next_any_due = 0.0           # the streams resume at the next tick
            self._listened = listened
        return self._listened

    def broadcast(self, msg):
        """To every link; while nobody listens, the HEARTBEAT only (so clients find the vehicle)."""
        heartbeat = msg.get_msgId() == C.MAVLINK_MSG_ID_HEARTBEAT
        if not heartbeat and not self.listened():
            return
        data = self.framer.frame(msg)
        now = time.monotonic() if heartbeat else None
        for link in self.links:
            if heartbeat:
                link.heartbeat_going(now)
            link.broadcast_bytes(data)
        self.tcp.broadcast_bytes(data)

    def _broadcast_to_all_and(self, peer, msg):
        """A changed parameter goes to every link (as PX4 does), and again to the client that set it
        if its link is lossy."""
        self.broadcast(msg)
        peer.send_extra_copies(msg)

    def _param_changed(self, name):
        self.broadcast(self.param_service.value_message(self.params.index_of[name]))

    def _saturated(self, msg_type, fields):
        if msg_type not in self.saturated_types and msg_type != "STATUSTEXT":
            self.saturated_types.add(msg_type)
            self.statustext(f"{msg_type}: {', '.join(fields)} out of range, sent saturated", 4)

    def bad_frames(self):
        return sum(l.bad_frames for l in self.links) + self.tcp.bad_frames

    def statustext(self, text, severity=6):
        self.log(f"[{self.kind}{self.state.sysid}] {text}")
        self.flight_log.text(text, severity)
        chunks = [text[i:i + STATUSTEXT_CHUNK] for i in range(0, len(text), STATUSTEXT_CHUNK)] or [""]
        if len(chunks) > 1:
            self.statustext_id = self.statustext_id % 65535 + 1   # one id per long text
        text_id = self.statustext_id if len(chunks) > 1 else 0
        for n, chunk in enumerate(chunks):
            self.broadcast(C.MAVLink_statustext_message(severity, chunk.encode(), text_id, n))

    def mode_changed(self):
        self.broadcast(self.telemetry.heartbeat())      # at once: QGC and MAVSDK watch for it
        self.broadcast(self.telemetry.current_mode())   # CURRENT_MODE: on any change (MAVLink standard modes)
        self.flight_log.status_changed()

    def arming_changed(self):
        armed = self.state.armed
        if armed:
            self.flight_log.armed_changed(True)         # a log per flight: it holds the "Armed" too
        self.broadcast(self.telemetry.heartbeat())
        self.statustext("Armed" if armed else "Disarmed", 6)
        if not armed:
            self.flight_log.armed_changed(False)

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
        self._store_missions()

    def _store_missions(self):
        try:
            self.mission_store.save(self.missions.lists)
        except OSError as exc:
            self.statustext(f"Mission storage failed: {exc}; the mission holds until restart", 3)

    def _restore_missions(self):
        """The lists the vehicle held when it stopped (PX4 keeps them across reboots)."""
        stored = self.mission_store.load(lambda item: check_coordinates(item) or self.profile.validate_item(item))
        for mission_type, items in stored.items():
            self.missions.lists[mission_type] = items
        if stored.get(C.MAV_MISSION_TYPE_MISSION):
            self.navigator.mission_changed()
            self.log(f"[{self.kind}{self.state.sysid}] restored the stored mission "
                     f"({len(stored[C.MAV_MISSION_TYPE_MISSION])} items)")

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
        self._store_missions()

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
            # Over a lossy link the answers a GCS waits for go out more than once (link_quality.py);
            # the full list does not: a GCS re-reads the values it missed one by one.
            reply = peer.send if kind == "PARAM_REQUEST_LIST" else peer.send_important
            self.param_service.handle(msg, reply, lambda m: self._broadcast_to_all_and(peer, m))
        elif kind.startswith("MISSION_"):
            self.missions.handle(msg, peer, peer.send_important)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.commands.handle(msg, peer.send)
        elif kind == "SET_MODE":
            self._set_mode_message(msg)
        elif kind == "FOLLOW_TARGET":
            self._follow_target(msg)
        elif kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET"):
            self._offboard_setpoint(msg)
        elif kind == "MANUAL_CONTROL":
            self.navigator.manual = (max(-1.0, min(1.0, msg.x / 1000.0)), max(-1.0, min(1.0, msg.r / 1000.0)))
            self.commander.manual_last_wall = self.clock.wall()      # for the manual-control-loss failsafe
        elif kind == "PING":
            if msg.target_system == 0:
                peer.send(C.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                peer.send(C.MAVLink_timesync_message(int(self.clock.sim_s * 1e9), msg.ts1))
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._ftp(msg, peer)
        elif kind == "LANDING_TARGET":
            self.landing_target(msg)
        elif kind == "SETUP_SIGNING":
            self._setup_signing(peer, msg)
        elif kind.startswith("LOG_"):
            self.log_service.handle(msg, peer)

    def _serve(self, peer, msg):
        """One GCS message. Whatever a message does wrong, the autopilot keeps flying and says so."""
        if not self.client_watching:        # a client spoke: its answers and the streams go out now
            self._listened = self.client_watching = True
            self._listened_at = time.monotonic()
            self.telemetry.next_any_due = 0.0
        try:
            self.handle_gcs(peer, msg)
        except Exception as exc:        # noqa: BLE001  (a bug must not take the vehicle down)
            self._handler_failed(peer, msg, exc)

    def _handler_failed(self, peer, msg, exc):
        """Counted, said once per message type, and answered: the client is not left waiting."""
        kind = msg.get_type()
        self.handler_failures[kind] = self.handler_failures.get(kind, 0) + 1
        if self.handler_failures[kind] == 1:
            self.statustext(f"Error handling {kind}: {type(exc).__name__}: {exc}", 3)
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        try:
            if kind in ("COMMAND_LONG", "COMMAND_INT"):
                peer.send(C.MAVLink_command_ack_message(msg.command, C.MAV_RESULT_FAILED, 0, 0, *source))
            elif kind.startswith("MISSION_") and kind != "MISSION_ACK":
                peer.send(C.MAVLink_mission_ack_message(*source, C.MAV_MISSION_ERROR,
                                                        getattr(msg, "mission_type", 0)))
        except Exception:               # noqa: BLE001  (a field the answer cannot carry: say nothing more)
            pass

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
        """SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT and SET_ATTITUDE_TARGET, read as PX4 reads them
        (offboard.py: frames, type_mask). One it accepts is the setpoint OFFBOARD flies
        and keeps the offboard stream fresh (mode entry, COM_OF_LOSS_T); a refusal says why."""
        target, refusal = self.offboard_input.read(msg)
        if refusal:
            self.statustext(refusal, 4)
        if target is not None:
            self.navigator.offboard = target
            self.commander.offboard_last_wall = self.clock.wall()

    def _setup_signing(self, peer, msg):
        """Only from this computer (PX4 trusts USB; a loopback peer is our equivalent): a stranger on
        the network must not set a key and lock the GCS out. While signing is on, only a packet
        signed with the current key gets here at all (links.py). SETUP_SIGNING has no ACK: a
        STATUSTEXT says what happened."""
        if msg.target_system != self.state.sysid:
            return
        if not peer.local:
            self.statustext("Signing setup refused: SETUP_SIGNING is accepted only from this computer", 4)
            return
        text = self.signing.setup(msg.secret_key, msg.initial_timestamp)
        self.signing.configure(self.framer.mav)
        self.statustext(text, 5)

    def landing_target(self, msg):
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

    def _ftp(self, msg, peer):
        """MAVLink FTP (ftp.py): the replies go to the client that asked, on its link."""
        client = (msg.get_srcSystem(), msg.get_srcComponent())
        for reply in self.ftp.handle(bytes(msg.payload), client):
            peer.send(C.MAVLink_file_transfer_protocol_message(0, *client, reply))

    # --- the control cycle's Python part (cycles.py runs it) -------------------------------------
    def cycle_start(self, time_usec):
        """The clock at a cycle's start; returns the time since the last cycle."""
        now_s = time_usec * 1e-6
        dt = 0.01 if self.last_sensor_t is None else max(now_s - self.last_sensor_t, 1e-4)
        self.last_sensor_t = now_s
        self.clock.advance(time_usec)
        self.steps += 1
        if not self.state.plant_ok:
            self.state.plant_ok = True
            if self.plant_lost_reported:
                self.statustext("Simulator link restored", 5)
                self.plant_lost_reported = False
        return dt

    def vehicle_checks(self):
        """Home once there is a position, failsafes while armed, --autostart."""
        if self.state.home is None:
            self.commander.ensure_home()
        if self.calibration.busy:
            self.calibration.tick()
        if self.state.armed and self.clock.sim_s >= self.next_failsafe_check_s:
            # PX4's commander checks its failsafes at about this rate; every outer step would cost
            # the flight loop a tenth of its speed.
            self.next_failsafe_check_s = self.clock.sim_s + FAILSAFE_CHECK_PERIOD_S
            self.commander.check_failsafes()
        if self.autostart:
            self._autostart()
        if self.clock.sim_s >= self.flight_log.next_due_s:
            self.flight_log.sample(self.clock.sim_s)

    def navigate(self):
        """The navigator's setpoint, where the controller's outer loops will read it."""
        if self.setpoint is None or not self.state.armed or self.controller.wants_setpoint():
            self.setpoint = self.navigator.update()

    def controls_changed(self, controls):
        self.controls = controls
        self.state.throttle = sum(controls[:4]) / 4 if self.kind == "rover" else (controls[3] + 1) / 2

    def account_load(self, busy_s, simulated_s):
        """SYS_STATUS.load: the share of the simulated time this process spent computing it."""
        self.load = 0.98 * self.load + 0.02 * min(busy_s / max(simulated_s, 1e-6), 1.0)

    def battery(self, msg):
        """BATTERY_STATUS from the plant (the battery monitor)."""
        s = self.state
        s.battery_voltage_v = msg.voltages[0] / 1000.0 if msg.voltages[0] != 65535 else s.battery_voltage_v
        s.battery_current_a = msg.current_battery / 100.0 if msg.current_battery >= 0 else 0.0
        if msg.battery_remaining >= 0:
            s.battery_remaining = msg.battery_remaining / 100.0
        if self.battery_fault:
            s.battery_remaining = min(s.battery_remaining, self.commander.battery_fault_remaining())

    def _autostart(self):
        """--autostart: arm and start the stored mission as soon as the vehicle is ready (sim time)."""
        if self.commander.prearm_failure() is None and self.state.home is not None and not self.calibration.busy:
            self.commander.set_mode("AUTO.MISSION")
            if self.commander.arm() is None:
                self.autostart = False

    def _check_plant(self):
        lost = self.cycles.housekeeping(self.clock.wall())
        if lost and self.state.plant_ok:
            self.state.plant_ok = False
            if self.cycles.connected_once and not self.plant_lost_reported:
                self.plant_lost_reported = True
                self.statustext("Simulator link lost: actuators off, sensors unhealthy", 2)

    # --- main loop -------------------------------------------------------------------------------------
    def run(self):
        last_housekeeping = 0.0
        while self.running:
            # Wake for a message, else for the housekeeping when it is due: often while something
            # waits on the wall clock (a mission transfer, the plant coming back), else seldom.
            busy = self.missions.busy or not self.state.plant_ok or self.log_service.sending
            every_s = HOUSEKEEPING_BUSY_S if busy else HOUSEKEEPING_IDLE_S
            wait_ms = max(0.0, (last_housekeeping + every_s - time.monotonic()) * 1000.0)
            if self.param_service.sending:      # a parameter list goes out in paced bursts (params.py)
                self.param_service.pump()
                wait_ms = min(wait_ms, PARAM_LIST_POLL_MS)
            ready = self.poller.poll(wait_ms)
            if len(ready) > 1:          # the plant first: a flooded GCS link must not delay its step
                plant_fd = getattr(self.cycles, "fd", None)
                ready.sort(key=lambda event: event[0] != plant_fd)
            for fd, _ in ready:
                on_readable = self.watched.get(fd)
                if on_readable is None:
                    self.poller.unregister(fd)
                else:
                    on_readable()
            now = time.monotonic()
            if self.log_service.sending:       # a bounded share of a log download per wake-up
                self.log_service.tick(now)
            if now - last_housekeeping >= HOUSEKEEPING_BUSY_S:
                last_housekeeping = now
                self._check_plant()
                self.missions.tick()
                self.telemetry.heartbeat_floor()
                for link in self.links:
                    link.expire_peers(now)
        self.close()

    def _serve_udp(self, link):
        for peer, msg in link.receive():
            self._serve(peer, msg)

    def _accept_tcp(self):
        conn = self.tcp.accept()
        if conn:
            fd = conn.fileno()
            self.watch(fd, lambda: self._serve_tcp(conn, fd))

    def _serve_tcp(self, conn, fd):
        for peer, msg in self.tcp.receive_from(conn):
            self._serve(peer, msg)
        if conn not in self.tcp.clients:
            self.unwatch(fd)

    def watch(self, fd, on_readable):
        self.poller.register(fd, select.POLLIN)
        self.watched[fd] = on_readable

    def unwatch(self, fd):
        """By number: the socket may be closed already (its fd must leave the poll set all the same)."""
        if self.watched.pop(fd, None) is not None:
            self.poller.unregister(fd)

    def stop(self, *_):
        self.running = False

    def close(self):
        self.ftp.close()
        if self.ftp_temp:
            shutil.rmtree(self.ftp_temp, ignore_errors=True)
        self.flight_log.close()
        self.log_service.close()
        self.signing.close()
        self.cycles.close()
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
