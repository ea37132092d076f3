"""The autopilot's end of the plant link: a TCP client of the world speaking the PX4 simulator
MAVLink API (HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION in; HIL_ACTUATOR_CONTROLS out).

The simulator sends the ground truth (HIL_STATE_QUATERNION) at a low default rate; the truth
estimator (SITL_EST_TRUTH=1) asks for it with every HIL_SENSOR by MAV_CMD_SET_MESSAGE_INTERVAL."""
import socket

from pymavlink.dialects.v20 import common as mavlink

from mavwire import AUTOPILOT_TO_PLANT, PLANT_TO_AUTOPILOT, Decoder, Encoder

RECONNECT_INTERVAL_S = 1.0


class PlantLink:
    hosted = False          # a simulator on the link, not a plant in this process (cycles.py)

    def __init__(self, host, port, sysid, log=print):
        self.address = (host, port)
        self.sysid = sysid
        self.log = log
        self.sock = None
        self.encoder = self.decoder = self.pack_actuators = None
        self.next_attempt_wall = 0.0
        self.connected_once = False
        self.tap = None             # callable(link_name, "in" | "out", raw bytes): the recorder's copy
        self.truth_every_cycle = False   # what this connection has asked the simulator for

    def fileno(self):
        return self.sock.fileno() if self.sock else -1

    @property
    def connected(self):
        return self.sock is not None

    def try_connect(self, now_wall):
        if self.sock is not None or now_wall < self.next_attempt_wall:
            return False
        self.next_attempt_wall = now_wall + RECONNECT_INTERVAL_S
        try:
            sock = socket.create_connection(self.address, timeout=0.5)
        except OSError:
            return False
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self.sock = sock
        self.encoder = Encoder(self.sysid, 1, AUTOPILOT_TO_PLANT)
        self.pack_actuators = self.encoder.packer(mavlink.MAVLink_hil_actuator_controls_message)
        self.decoder = Decoder(PLANT_TO_AUTOPILOT)
        self.truth_every_cycle = False
        self.log(f"[plant] connected to simulator at {self.address[0]}:{self.address[1]}")
        self.connected_once = True
        return True

    def receive(self):
        """Messages waiting on the link; [] when none. Disconnects on EOF."""
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            self.close("simulator closed the connection")
            return []
        if self.tap:
            self.tap("plant", "in", data)
        return self.decoder.feed(data)

    def send_actuators(self, time_usec, controls, armed):
        mode = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        self._send(self.pack_actuators(time_usec, controls, mode, 0))

    def want_truth_every_cycle(self, wanted: bool, cycle_s: float):
        """Ask the simulator for HIL_STATE_QUATERNION with every HIL_SENSOR (or back to its default)."""
        if wanted == self.truth_every_cycle or self.sock is None:
            return
        self.truth_every_cycle = wanted
        interval_us = cycle_s * 1e6 if wanted else 0.0
        self._send(self.encoder.pack(mavlink.MAVLink_command_long_message, 0, 0,
                                     mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, interval_us, 0, 0, 0, 0, 0))

    def _send(self, data):
        if self.tap:
            self.tap("plant", "out", data)
        try:
            self.sock.sendall(data)
        except OSError:
            self.close("send to simulator failed")

    def close(self, why):
        if self.sock is not None:
            self.log(f"[plant] link lost: {why}")
            self.sock.close()
            self.sock = None
