"""The world's side of the PX4 simulator MAVLink API (DESIGN 3) for one vehicle whose plant the world
steps itself: X-Plane, or the internal plant with `--plant-link mavlink`. TCP 4560+i, MAVLink 2:
HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, BATTERY_STATUS and LANDING_TARGET to the autopilot,
HIL_ACTUATOR_CONTROLS back, one per HIL_SENSOR (lockstep).

Free-running plants (X-Plane, bridge/plants/xplane_plant.py, `free_running = True`) are not stepped
physically: the world calls their `step` to send controls and poll, keeps awaiting the reply to each
HIL_SENSOR it sends, and withholds HIL_SENSOR while the plant's data is not `sensors_valid`, so the
autopilot detects the plant-link loss itself.
"""
import math
import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from mavwire import AUTOPILOT_TO_PLANT, PLANT_TO_AUTOPILOT, Decoder, Encoder

from . import cosim, sensor_messages

# HIL_SENSOR.fields_updated: accel, gyro, mag, abs pressure, pressure alt, temperature.
HIL_SENSOR_FIELDS = 0x1FFF
# HIL_STATE_QUATERNION (ground truth) goes with every HIL_SENSOR up to this rate; an autopilot that
# estimates from the truth asks for more with MAV_CMD_SET_MESSAGE_INTERVAL on the plant link.
TRUTH_DEFAULT_RATE_HZ = 50.0


def _int16(value: float) -> int:
    """Rounded and clamped to the int16 fields of HIL_STATE_QUATERNION."""
    return max(-32767, min(32767, int(round(value))))


class SimulatorLinkSlot:
    """One vehicle on the PX4 simulator link: its TCP server, connection, framing and lockstep state."""

    hosted = False

    def __init__(self, world, index, spec, plant, sensors, camera, period_steps, bind_host):
        self.world = world
        self.index = index
        self.spec = spec
        self.plant = plant
        self.sensors = sensors
        self.camera = camera
        self.period_steps = period_steps                # a HIL_SENSOR every this many world steps
        self.plant_period_steps = max(1, round(world.rate_hz / plant.rate_hz))
        self.label = f"{spec.kind}{index}"
        try:
            self.server = socket.create_server((bind_host, spec.port), reuse_port=False)
        except OSError as exc:
            raise OSError(exc.errno, f"{self.label}'s plant port TCP {bind_host}:{spec.port}: {exc.strerror}") from exc
        self.server.setblocking(False)
        self.conn = None
        self.encoder = self.pack_sensor = self.decoder = None
        self.awaiting_reply = False
        self.asked_at_wall = 0.0
        self.controls = [0.0] * 16
        self.replies = 0
        self.withheld = False       # free-running plant without usable data: no HIL_SENSOR meanwhile
        self.truth_period_steps = self._truth_period(0.0)     # HIL_STATE_QUATERNION every this many steps
        self._deck_framer = None

    @property
    def truth(self):
        return self.plant.truth

    @property
    def ready(self):
        return self.conn is not None

    @property
    def known_us(self):
        """The simulated time of the truth the world holds of it: now (the world steps its plant)."""
        return self.world.step_count * self.world.cosim_step_us // self.world.cosim_steps

    # --- connections ------------------------------------------------------------------------
    def accept(self):
        world = self.world
        try:
            conn, addr = self.server.accept()
        except OSError:
            return                                  # the client gave up before we took it
        if self.conn is not None:
            # One autopilot per vehicle: a second client must not take the plant over (the autopilot
            # reconnects only after its own connection closed, which the world sees as an EOF first).
            world.log(f"[world] {self.label}: refused a second connection from {addr[0]}:{addr[1]} "
                      "(its autopilot is connected)")
            conn.close()
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn = conn
        self.encoder = Encoder(0, 0, PLANT_TO_AUTOPILOT)
        self.pack_sensor = self.encoder.packer(mavlink.MAVLink_hil_sensor_message)
        self.decoder = Decoder(AUTOPILOT_TO_PLANT)
        self.awaiting_reply = False
        self.truth_period_steps = self._truth_period(0.0)      # a new autopilot: default rate
        world.watch(conn, self.read)
        world.log(f"[world] {self.label}: autopilot connected from {addr[0]}:{addr[1]}")

    def drop(self):
        if self.conn is None:
            return
        self.world.unwatch(self.conn)
        self.conn.close()
        self.conn = None
        self.awaiting_reply = False
        self.controls = [0.0] * 16

    def read(self):
        world = self.world
        try:
            data = self.conn.recv(65536)
        except (ConnectionError, OSError):
            data = b""
        if not data:
            world.log(f"[world] {self.label}: autopilot disconnected at t={world.time_s:.2f}s")
            self.drop()
            return
        if world.tap:
            world.tap(self.index, "in", data)
        for msg in self.decoder.feed(data):
            if self.conn is None:                # an answer failed and dropped the peer mid-read
                return
            if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                controls = msg.controls
                total = sum(controls)            # inf - inf and NaN - NaN are NaN: a cheap all-finite test
                self.controls = controls if total - total == 0.0 else \
                    [c if math.isfinite(c) else 0.0 for c in controls]
                self.awaiting_reply = False
                self.replies += 1
            else:
                self._command(msg)

    def _command(self, msg):
        """COMMAND_LONG on the plant link: only SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION."""
        ok = (msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
              and msg.param1 == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION and math.isfinite(msg.param2))
        if ok:
            self.truth_period_steps = self._truth_period(msg.param2)
        result = mavlink.MAV_RESULT_ACCEPTED if ok else (
            mavlink.MAV_RESULT_DENIED if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            else mavlink.MAV_RESULT_UNSUPPORTED)
        self._send(self.encoder.pack(mavlink.MAVLink_command_ack_message, msg.command, result, 0, 0,
                                     msg.get_srcSystem(), msg.get_srcComponent()))

    def _truth_period(self, interval_us: float) -> int:
        """Steps between truth messages, a multiple of the HIL_SENSOR period: interval 0 is the
        default rate, -1 none, else the interval asked for (at most one per HIL_SENSOR)."""
        if interval_us < 0:
            return 0
        sensor_rate_hz = self.world.rate_hz / self.period_steps
        every_s = 1.0 / TRUTH_DEFAULT_RATE_HZ if interval_us == 0 else interval_us * 1e-6
        return self.period_steps * max(1, round(every_s * sensor_rate_hz))

    def _send(self, data: bytes) -> bool:
        world = self.world
        if self.conn is None:
            return False
        if world.tap:
            world.tap(self.index, "out", data)
        try:
            self.conn.sendall(data)
            return True
        except (ConnectionError, OSError):
            world.log(f"[world] {self.label}: send failed, autopilot dropped")
            self.drop()
            return False

    # --- lockstep -----------------------------------------------------------------------------
    def waiting(self) -> bool:
        return self.awaiting_reply and self.conn is not None

    def stop_waiting(self):
        self.awaiting_reply = False

    def deck_framer(self):
        """ODOMETRY with this vehicle's system id (its deck goes to hosted helicopters under it)."""
        if self._deck_framer is None:
            self._deck_framer = cosim.OdometryFramer(Encoder(self.spec.sysid, 1, (mavlink.MAVLink_odometry_message,)))
        return self._deck_framer

    def due(self, step_count) -> bool:
        return self.conn is not None and step_count % self.period_steps == 0 and self._plant_data_usable()

    def send_sensors(self):
        """HIL_GPS (when a fix is due), HIL_STATE_QUATERNION (when due), BATTERY_STATUS (1 Hz), then HIL_SENSOR:
        the autopilot runs one cycle per HIL_SENSOR, so it comes last and closes the batch."""
        world = self.world
        truth = self.plant.truth
        time_usec = int(round(world.time_s * 1e6))
        pack = self.encoder.pack
        batch = b""
        fix = self.sensors.gps(truth, world.time_s)
        if fix is not None:
            batch += pack(*sensor_messages.hil_gps(fix, time_usec))
        if self.truth_period_steps and world.step_count % self.truth_period_steps == 0:
            batch += pack(*self._truth_message(time_usec))
        if world.step_count % world.battery_period_steps == 0:
            batch += pack(*sensor_messages.battery_status(truth))
        if self.camera is not None:
            pad = world.pad_near(truth.pos_ned_m)
            seen = self.camera.sample(truth, pad, world.time_s) if pad is not None else None
            if seen is not None:
                batch += pack(*sensor_messages.landing_target(seen, time_usec))
        (ax, ay, az), (gx, gy, gz), (mx, my, mz), press_hpa, press_alt, temp = \
            self.sensors.imu(truth, self.period_steps * world.dt)
        sensor = self.pack_sensor(time_usec, ax, ay, az, gx, gy, gz, mx, my, mz, press_hpa, 0.0, press_alt, temp,
                                  HIL_SENSOR_FIELDS, 0)
        if self._send(batch + sensor if batch else sensor):
            self.awaiting_reply = True
            self.asked_at_wall = time.monotonic()

    def _truth_message(self, time_usec: int):
        t = self.plant.truth
        lat, lon, alt = self.world.frame.to_geodetic(*t.pos_ned_m)
        vn, ve, vd = t.vel_ned_m_s
        fx, fy, fz = t.specific_force_body_m_s2
        speed_cm_s = _int16(math.sqrt(vn * vn + ve * ve + vd * vd) * 100)
        return (
            mavlink.MAVLink_hil_state_quaternion_message, time_usec, t.quat_wxyz, *t.omega_body_rad_s,
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            _int16(vn * 100), _int16(ve * 100), _int16(vd * 100), speed_cm_s, speed_cm_s,
            _int16(fx / 9.80665 * 1000), _int16(fy / 9.80665 * 1000), _int16(fz / 9.80665 * 1000))

    def _plant_data_usable(self) -> bool:
        """False while a free-running plant has no usable data: its HIL_SENSOR is withheld, so the
        autopilot's own plant-link watchdog fires (DESIGN 3). Lockstep plants are always usable."""
        usable = getattr(self.plant, "sensors_valid", True)
        if usable == self.withheld:
            self.withheld = not usable
            why = getattr(self.plant, "status", "")
            self.world.log(f"[world] {self.label}: HIL_SENSOR {'withheld' if self.withheld else 'resumed'} at "
                           f"t={self.world.time_s:.2f}s (plant link {getattr(why, 'value', why)})")
        return usable

    def close(self):
        self.drop()
        if hasattr(self.plant, "close"):
            self.plant.close()            # an X-Plane link unsubscribes and releases its overrides
        self.world.unwatch(self.server)
        self.server.close()
