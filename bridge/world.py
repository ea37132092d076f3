"""The world: owns simulated time and every vehicle's plant, and serves the PX4 simulator MAVLink
API (DESIGN section 3) to one autopilot per vehicle over TCP, in lockstep.

One step of the world is the shortest lockstep period (400 Hz with a helicopter, 50 Hz for rovers
alone); a plant that `substeps` splits the step into its own physics steps. A vehicle's autopilot is
sent HIL_SENSOR every `period_steps` steps and the world does not advance until every connected autopilot has
answered its last HIL_SENSOR with HIL_ACTUATOR_CONTROLS.

Free-running plants (X-Plane, bridge/plants/xplane_plant.py, `free_running = True`) are not stepped
physically: the world calls their `step` to send controls and poll, keeps awaiting the reply to each
HIL_SENSOR it sends, and withholds HIL_SENSOR while the plant's data is not `sensors_valid`, so the
autopilot detects the plant-link loss itself. Such worlds need a finite speed-up (X-Plane's own speed).
"""
import math
import select
import socket
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from geodesy import LocalFrame
from mavwire import AUTOPILOT_TO_PLANT, PLANT_TO_AUTOPILOT, Decoder, Encoder

from .plants.heli import HeliPlant
from .plants.ugv import UgvPlant
from .sensors import LandingCamera, SensorNoise, SensorSuite
from .wind import Wind

PHYSICS_RATE_HZ = 400          # the world's fastest base step; each plant steps at its own divisor of it
# HIL_SENSOR (= autopilot control-cycle) rate by vehicle: the rover's speed and heading loops run at
# 50 Hz (reference vehicle-dynamics.md 7.6: 50-100 Hz), the helicopter's rate loop at 400 Hz.
DEFAULT_SENSOR_RATE_HZ = {"rover": 50.0, "heli": 400.0}
# HIL_SENSOR.fields_updated: accel, gyro, mag, abs pressure, pressure alt, temperature.
HIL_SENSOR_FIELDS = 0x1FFF
REPLY_TIMEOUT_S = 5.0   # wall time an autopilot may take to answer before it leaves lockstep
# HIL_STATE_QUATERNION (ground truth) goes with every HIL_SENSOR up to this rate; an autopilot that
# estimates from the truth asks for more with MAV_CMD_SET_MESSAGE_INTERVAL on the plant link.
TRUTH_DEFAULT_RATE_HZ = 50.0
CHARGER_POWER_W = 400.0  # the deck's charger: a 12S 5 Ah pack (222 Wh) from empty in ~35 min


@dataclass
class VehicleSpec:
    kind: str                    # "rover" or "heli"
    port: int
    spawn_ned_m: tuple = (0.0, 0.0, 0.0)
    spawn_yaw_rad: float = 0.0
    sensor_rate_hz: float | None = None      # None: the vehicle's default (DEFAULT_SENSOR_RATE_HZ)
    plant: object = None                     # a plant to hold instead of the internal one (an XPlanePlant)


@dataclass
class _Slot:
    spec: VehicleSpec
    plant: object
    sensors: SensorSuite
    period_steps: int
    plant_period_steps: int
    server: socket.socket
    conn: socket.socket | None = None
    encoder: Encoder | None = None
    pack_sensor: object = None      # the encoder's HIL_SENSOR framing function (every cycle)
    decoder: Decoder | None = None
    awaiting_reply: bool = False
    asked_at_wall: float = 0.0
    controls: list = field(default_factory=lambda: [0.0] * 16)
    replies: int = 0
    label: str = ""
    withheld: bool = False       # free-running plant without usable data: no HIL_SENSOR meanwhile
    camera: LandingCamera | None = None
    truth_period_steps: int = 1     # HIL_STATE_QUATERNION every this many steps (0: never)


@dataclass
class WindSpec:
    speed_m_s: float = 0.0
    dir_from_deg: float = 0.0
    turbulence: str = "none"


def _int16(value: float) -> int:
    """Rounded and clamped to the int16 fields of HIL_STATE_QUATERNION."""
    return max(-32767, min(32767, int(round(value))))


def make_plant(kind: str, seed: int, wind: WindSpec):
    if kind == "rover":
        return UgvPlant()
    if kind == "heli":
        return HeliPlant(seed=seed, wind=Wind(speed_m_s=wind.speed_m_s, dir_from_deg=wind.dir_from_deg,
                                              turbulence=wind.turbulence, seed=seed))
    raise ValueError(f"unknown vehicle kind {kind!r}: 'rover' or 'heli'")


class World:
    def __init__(self, specs, home=(39.6766, -104.9619, 1640.0), seed=0, speedup=1.0,
                 bind_host="127.0.0.1", noise: SensorNoise | None = None, log=print, wind: WindSpec | None = None):
        self.home = home
        self.frame = LocalFrame(*home)
        self.speedup = speedup            # float factor, or math.inf for as fast as possible
        self.time_s = 0.0
        self.step_count = 0
        self.log = log
        # poll(2) directly: at 400 Hz the selectors module's bookkeeping costs more than the wait itself.
        self.poller = select.poll()
        self.watched = {}                 # fd -> ("accept" | "data", slot)
        self.slots = []
        self.observers = []               # callables(world) after each physics step
        self.tap = None                   # callable(vehicle_index, "in" | "out", raw bytes): plant-link copy
        wind = wind or WindSpec()
        plants = [spec.plant or make_plant(spec.kind, seed * 1000 + i, wind) for i, spec in enumerate(specs)]
        if math.isinf(speedup) and any(getattr(p, "free_running", False) for p in plants):
            raise ValueError("a free-running plant (X-Plane) needs a finite speed-up, not max")
        self.decks = [p for p in plants if isinstance(p, UgvPlant)]
        for plant in plants:
            if isinstance(plant, HeliPlant):
                plant.surface = self.surface_at
        # The base step is the fastest lockstep exchange, or the rate of a plant that cannot split a
        # longer step itself: a rover-only world steps at its 50 Hz HIL_SENSOR rate and the UGV plant
        # takes four 5 ms steps inside each (the same arithmetic as four world steps, less overhead).
        sensor_rates = [spec.sensor_rate_hz or DEFAULT_SENSOR_RATE_HZ[spec.kind] for spec in specs]
        plant_rates = [p.rate_hz for p in plants if not getattr(p, "substeps", False)]
        self.rate_hz = max(sensor_rates + plant_rates, default=PHYSICS_RATE_HZ)
        self.dt = 1.0 / self.rate_hz
        self.poll_every_steps = max(1, round(0.04 * self.rate_hz))
        self.battery_period_steps = max(1, round(self.rate_hz))      # BATTERY_STATUS at 1 Hz
        # Decks first: a helicopter is placed at rest on whatever is below its spawn point.
        for spec, plant in sorted(zip(specs, plants), key=lambda sp: isinstance(sp[1], HeliPlant)):
            plant.reset(spec.spawn_ned_m, spec.spawn_yaw_rad)
        for i, (spec, plant) in enumerate(zip(specs, plants)):
            server = socket.create_server((bind_host, spec.port), reuse_port=False)
            server.setblocking(False)
            rate_hz = spec.sensor_rate_hz or DEFAULT_SENSOR_RATE_HZ[spec.kind]
            slot = _Slot(spec=spec, plant=plant,
                         sensors=SensorSuite(self.frame, seed=seed * 1000 + i, noise=noise),
                         period_steps=max(1, round(self.rate_hz / rate_hz)),
                         plant_period_steps=max(1, round(self.rate_hz / plant.rate_hz)),
                         server=server, label=f"{spec.kind}{i}")
            slot.truth_period_steps = self._truth_period(slot, 0.0)
            if isinstance(plant, HeliPlant):
                slot.camera = LandingCamera(seed * 1000 + 500 + i)
            self._watch(server, "accept", slot)
            self.slots.append(slot)

    def surface_at(self, north_m, east_m):
        """What a helicopter standing at (north, east) rests on: a UGV's deck, else flat ground."""
        for deck in self.decks:
            found = deck.deck_surface(north_m, east_m)
            if found is not None:
                return found
        return None

    def _charge_docked(self, slot):
        """A helicopter parked on a deck with its motor off charges from the deck."""
        plant = slot.plant
        if not isinstance(plant, HeliPlant) or not plant.truth.on_ground or slot.controls[4] > 0.01:
            return
        t = plant.truth
        deck = self.surface_at(t.pos_ned_m[0], t.pos_ned_m[1])
        if deck is not None and abs(t.pos_ned_m[2] - deck[0]) < 0.3:
            plant.battery_recharge(CHARGER_POWER_W, self.dt * slot.plant_period_steps)

    # --- connections ------------------------------------------------------------------------
    def _accept(self, slot: _Slot):
        conn, addr = slot.server.accept()
        if slot.conn is not None:
            self.log(f"[world] {slot.label}: new autopilot connection replaces the old one")
            self._drop(slot)
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        slot.conn = conn
        slot.encoder = Encoder(0, 0, PLANT_TO_AUTOPILOT)
        slot.pack_sensor = slot.encoder.packer(mavlink.MAVLink_hil_sensor_message)
        slot.decoder = Decoder(AUTOPILOT_TO_PLANT)
        slot.awaiting_reply = False
        slot.truth_period_steps = self._truth_period(slot, 0.0)      # a new autopilot: default rate
        self._watch(conn, "data", slot)
        self.log(f"[world] {slot.label}: autopilot connected from {addr[0]}:{addr[1]}")

    def _drop(self, slot: _Slot):
        if slot.conn is None:
            return
        self._unwatch(slot.conn)
        slot.conn.close()
        slot.conn = None
        slot.awaiting_reply = False
        slot.controls = [0.0] * 16

    def _read(self, slot: _Slot):
        try:
            data = slot.conn.recv(65536)
        except (ConnectionError, OSError):
            data = b""
        if not data:
            self.log(f"[world] {slot.label}: autopilot disconnected at t={self.time_s:.2f}s")
            self._drop(slot)
            return
        if self.tap:
            self.tap(self.slots.index(slot), "in", data)
        for msg in slot.decoder.feed(data):
            if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                controls = msg.controls
                total = sum(controls)            # inf - inf and NaN - NaN are NaN: a cheap all-finite test
                slot.controls = controls if total - total == 0.0 else \
                    [c if math.isfinite(c) else 0.0 for c in controls]
                slot.awaiting_reply = False
                slot.replies += 1
            else:
                self._command(slot, msg)

    def _command(self, slot: _Slot, msg):
        """COMMAND_LONG on the plant link: only SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION."""
        ok = (msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
              and msg.param1 == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION and math.isfinite(msg.param2))
        if ok:
            slot.truth_period_steps = self._truth_period(slot, msg.param2)
        result = mavlink.MAV_RESULT_ACCEPTED if ok else (
            mavlink.MAV_RESULT_DENIED if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            else mavlink.MAV_RESULT_UNSUPPORTED)
        self._send(slot, slot.encoder.pack(mavlink.MAVLink_command_ack_message, msg.command, result, 0, 0,
                                           msg.get_srcSystem(), msg.get_srcComponent()))

    def _truth_period(self, slot: _Slot, interval_us: float) -> int:
        """Steps between truth messages, a multiple of the HIL_SENSOR period: interval 0 is the
        default rate, -1 none, else the interval asked for (at most one per HIL_SENSOR)."""
        if interval_us < 0:
            return 0
        sensor_rate_hz = self.rate_hz / slot.period_steps
        every_s = 1.0 / TRUTH_DEFAULT_RATE_HZ if interval_us == 0 else interval_us * 1e-6
        return slot.period_steps * max(1, round(every_s * sensor_rate_hz))

    def _watch(self, sock, kind, slot):
        self.poller.register(sock.fileno(), select.POLLIN)
        self.watched[sock.fileno()] = (kind, slot)

    def _unwatch(self, sock):
        fd = sock.fileno()
        if self.watched.pop(fd, None) is not None:
            self.poller.unregister(fd)

    def _poll(self, timeout_s):
        for fd, _ in self.poller.poll(timeout_s * 1000.0):
            kind, slot = self.watched.get(fd, (None, None))
            if kind == "accept":
                self._accept(slot)
            elif kind == "data" and slot.conn is not None and slot.conn.fileno() == fd:
                self._read(slot)

    def wait_for_autopilots(self, timeout_s=None):
        """Block until every vehicle has an autopilot connected (sim time does not run meanwhile)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while any(s.conn is None for s in self.slots):
            if deadline is not None and time.monotonic() > deadline:
                missing = [s.label for s in self.slots if s.conn is None]
                raise TimeoutError(f"autopilots did not connect: {', '.join(missing)}")
            self._poll(0.2)

    # --- lockstep -----------------------------------------------------------------------------
    def _send_sensors(self, slot: _Slot):
        """HIL_GPS (when a fix is due), HIL_STATE_QUATERNION (when due), BATTERY_STATUS (1 Hz), then HIL_SENSOR:
        the autopilot runs one cycle per HIL_SENSOR, so it comes last and closes the batch."""
        truth = slot.plant.truth
        time_usec = int(round(self.time_s * 1e6))
        pack = slot.encoder.pack
        batch = b""
        fix = slot.sensors.gps(truth, self.time_s)
        if fix is not None:
            batch += pack(*self._gps_message(fix, time_usec))
        if slot.truth_period_steps and self.step_count % slot.truth_period_steps == 0:
            batch += pack(*self._truth_message(slot, time_usec))
        if self.step_count % self.battery_period_steps == 0:
            batch += pack(*self._battery_message(truth))
        if slot.camera is not None and self.decks:
            seen = slot.camera.sample(truth, self.decks[0].deck_centre_ned(), self.time_s)
            if seen is not None:
                batch += pack(
                    mavlink.MAVLink_landing_target_message, time_usec, 0, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                    seen["angle_x"], seen["angle_y"], seen["distance"], 0.5, 0.5, *seen["offset_ned"],
                    [1.0, 0.0, 0.0, 0.0], mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)
        (ax, ay, az), (gx, gy, gz), (mx, my, mz), press_hpa, press_alt, temp = \
            slot.sensors.imu(truth, slot.period_steps * self.dt)
        sensor = slot.pack_sensor(time_usec, ax, ay, az, gx, gy, gz, mx, my, mz, press_hpa, 0.0, press_alt, temp,
                                  HIL_SENSOR_FIELDS, 0)
        if self._send(slot, batch + sensor if batch else sensor):
            slot.awaiting_reply = True
            slot.asked_at_wall = time.monotonic()

    @staticmethod
    def _gps_message(fix, time_usec):
        vn, ve, vd = fix["vel_ned"]
        cog = math.degrees(math.atan2(ve, vn)) % 360.0
        return (
            mavlink.MAVLink_hil_gps_message, time_usec, 3, int(round(fix["lat_deg"] * 1e7)), int(round(fix["lon_deg"] * 1e7)),
            int(round(fix["alt_m"] * 1000)), int(fix["eph_m"] * 100), int(fix["epv_m"] * 100),
            int(round(math.hypot(vn, ve) * 100)), int(round(vn * 100)), int(round(ve * 100)),
            int(round(vd * 100)), int(round(cog * 100)) % 36000, fix["satellites"], 0, 0)

    def _send(self, slot: _Slot, data: bytes) -> bool:
        if self.tap:
            self.tap(self.slots.index(slot), "out", data)
        try:
            slot.conn.sendall(data)
            return True
        except (ConnectionError, OSError):
            self.log(f"[world] {slot.label}: send failed, autopilot dropped")
            self._drop(slot)
            return False

    @staticmethod
    def _battery_message(truth):
        cells = [65535] * 10
        cells[0] = min(int(truth.battery_voltage_v * 1000), 65534)
        return (
            mavlink.MAVLink_battery_status_message, 0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells,
            int(truth.battery_current_a * 100), -1, -1, int(round(truth.battery_remaining * 100)), 0,
            mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)

    def _truth_message(self, slot: _Slot, time_usec: int):
        t = slot.plant.truth
        lat, lon, alt = self.frame.to_geodetic(*t.pos_ned_m)
        vn, ve, vd = t.vel_ned_m_s
        fx, fy, fz = t.specific_force_body_m_s2
        speed_cm_s = _int16(math.sqrt(vn * vn + ve * ve + vd * vd) * 100)
        return (
            mavlink.MAVLink_hil_state_quaternion_message, time_usec, t.quat_wxyz, *t.omega_body_rad_s,
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            _int16(vn * 100), _int16(ve * 100), _int16(vd * 100), speed_cm_s, speed_cm_s,
            _int16(fx / 9.80665 * 1000), _int16(fy / 9.80665 * 1000), _int16(fz / 9.80665 * 1000))

    def _await_replies(self):
        waiting = [s for s in self.slots if s.awaiting_reply]
        last = time.monotonic()
        while waiting:
            self._poll(0.5)
            waiting = [s for s in waiting if s.awaiting_reply and s.conn is not None]
            if not waiting:
                return
            now = time.monotonic()
            if now - last > 1.0:
                # The world itself was suspended (SIGSTOP, a debugger): not the autopilots' delay.
                for s in waiting:
                    s.asked_at_wall += now - last - 0.5
            last = now
            for s in waiting:
                if s.awaiting_reply and now - s.asked_at_wall > REPLY_TIMEOUT_S:
                    self.log(f"[world] {s.label}: no actuator reply for {REPLY_TIMEOUT_S:.0f}s, "
                             "leaving it out of lockstep until it answers")
                    s.awaiting_reply = False

    def step(self):
        """Advance the world by one physics step, in lockstep with the autopilots."""
        if self.step_count % self.poll_every_steps == 0:
            self._poll(0)         # accept connections and notice hang-ups at least every 40 ms
        asked = False
        for slot in self.slots:
            if slot.conn is not None and self.step_count % slot.period_steps == 0 and self._plant_data_usable(slot):
                self._send_sensors(slot)
                asked = True
        if asked:
            self._await_replies()
        for slot in self.slots:
            if self.step_count % slot.plant_period_steps == 0:
                slot.plant.step(slot.controls, self.dt * slot.plant_period_steps)
                if self.decks and slot.spec.kind == "heli":
                    self._charge_docked(slot)
        self.step_count += 1
        self.time_s = self.step_count * self.dt
        for observer in self.observers:
            observer(self)

    # --- free-running plants (X-Plane) ----------------------------------------------------------------
    def _plant_data_usable(self, slot: _Slot) -> bool:
        """False while a free-running plant has no usable data: its HIL_SENSOR is withheld, so the
        autopilot's own plant-link watchdog fires (DESIGN 3). Lockstep plants are always usable."""
        usable = getattr(slot.plant, "sensors_valid", True)
        if usable == slot.withheld:
            slot.withheld = not usable
            why = getattr(slot.plant, "status", "")
            self.log(f"[world] {slot.label}: HIL_SENSOR {'withheld' if slot.withheld else 'resumed'} at "
                     f"t={self.time_s:.2f}s (plant link {getattr(why, 'value', why)})")
        return usable

    def run(self, duration_s=None, should_stop=lambda: False, progress_every_s=None):
        wall_start = time.monotonic()
        sim_start = self.time_s
        next_progress = sim_start + (progress_every_s or math.inf)
        while not should_stop():
            if duration_s is not None and self.time_s - sim_start >= duration_s - 1e-9:
                break
            self.step()
            if math.isfinite(self.speedup):
                ahead = (self.time_s - sim_start) / self.speedup - (time.monotonic() - wall_start)
                if ahead > 0.002:
                    self._poll(ahead)      # sleep, but keep accepting connections
                elif ahead < -1.0:
                    # More than a second behind (a stall, a suspended process): pace from here on
                    # instead of racing to catch up.
                    wall_start, sim_start = time.monotonic(), self.time_s
            if self.time_s >= next_progress:
                next_progress += progress_every_s
                rtf = (self.time_s - sim_start) / max(time.monotonic() - wall_start, 1e-9)
                self.log(f"[world] t={self.time_s:7.1f}s  real-time factor {rtf:5.1f}x")

    def close(self):
        for slot in self.slots:
            self._drop(slot)
            if hasattr(slot.plant, "close"):
                slot.plant.close()            # an X-Plane link unsubscribes and releases its overrides
            self._unwatch(slot.server)
            slot.server.close()
