"""Fuzz targets: where frames go and how to know they were taken. A MAVLink port is synchronised
after every batch by a frame its owner must answer (PING on the autopilot's links, a COMMAND_LONG
on the world's plant port), behind 280 zero bytes that complete any frame a damaged length left
open: so every frame counted reached the parser, and a port that stops answering is seen at once.
A decoder in this process is called directly; anything but its own protocol error is a crash.

A new target (the DroneCAN decoder a later issue adds) is one function registered in DECODERS:
it takes a datagram and returns nothing or raises its protocol error.
"""
import logging
import math
import socket
import time

from bridge.xplane import client as xpc
from bridge.xplane import protocol as xp

from .dialect import M

PAD = bytes(280)                 # longer than any MAVLink frame: ends whatever a damaged header began
SYNC_TIMEOUT_S = 3.0


class MavlinkPort:
    """A socket to one of a process's MAVLink ports, with a parser for what comes back."""

    def __init__(self, name, sock, address=None, stream=False):
        self.name = name
        self.sock = sock
        self.address = address
        self.stream = stream
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.mav = M.MAVLink(None, srcSystem=250, srcComponent=190)
        self.replies = 0
        self.syncs = 0

    @classmethod
    def udp(cls, name, port):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        sock.setblocking(False)
        return cls(name, sock, ("127.0.0.1", port))

    @classmethod
    def tcp(cls, name, port):
        sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        sock.setblocking(False)
        return cls(name, sock, stream=True)

    def send(self, datagrams):
        for data in datagrams:
            self._write(data)
            self.drain()

    def _write(self, data):
        if self.stream:
            view = memoryview(data)
            while view:
                try:
                    view = view[self.sock.send(view):]
                except BlockingIOError:
                    self.drain()
                    time.sleep(0.0005)
        else:
            self.sock.sendto(data, self.address)

    def drain(self):
        """Read what came back; [messages]."""
        out = []
        while True:
            try:
                data = self.sock.recv(1 << 20)
            except (BlockingIOError, InterruptedError):
                return out
            if not data:
                raise ConnectionError(f"{self.name}: the peer closed the connection")
            got = [m for m in (self.parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
            self.replies += len(got)
            out += got

    def sync(self, question, is_answer):
        """Send `question` behind the padding; True once is_answer(msg) for a message that came back."""
        self.syncs += 1
        self._write(PAD + question.pack(self.mav))
        deadline = time.monotonic() + SYNC_TIMEOUT_S
        while time.monotonic() < deadline:
            if any(is_answer(m) for m in self.drain()):
                return True
            time.sleep(0.0005)
        return False

    def ping(self):
        """The autopilot answers a PING to everyone (target 0) with its sequence number."""
        seq = self.syncs & 0xFFFFFFFF
        return self.sync(M.MAVLink_ping_message(0, seq, 0, 0),
                         lambda m: m.get_type() == "PING" and m.seq == seq and m.target_system == 250)

    def command_ack(self):
        """The world answers any COMMAND_LONG on its plant port with a COMMAND_ACK of that command."""
        command = 40000 + self.syncs % 1000
        return self.sync(M.MAVLink_command_long_message(0, 0, command, 0, *[0.0] * 7),
                         lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)

    def close(self):
        self.sock.close()


# --- X-Plane: the bridge's decoder and its link's state, in this process ----------------------------------

PURE_DECODERS = (xp.decode_reply, xp.decode_data, xp.decode_rref_reply, xp.decode_rpos_reply, xp.decode_becn,
                 xp.decode_rref_request, xp.decode_dref, xp.decode_vehx, xp.decode_cmnd, xp.decode_row_select,
                 xp.decode_rpos_request)


class XPlaneDecoder:
    """The bridge's X-Plane link (bridge/xplane/client.py) fed datagrams as from its X-Plane, with a
    clock of our own; its replies go to a socket of ours. Each datagram also goes through every pure
    decoder of protocol.py."""

    name = "xplane"

    def __init__(self, vehicle="helicopter"):
        logging.getLogger(xpc.__name__).setLevel(logging.ERROR)    # its link-lost notes, by the thousand
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        self.sink.setblocking(False)
        self.link = xpc.XPlaneLink(vehicle=vehicle, host="127.0.0.1", port=self.sink.getsockname()[1],
                                   local_port=0, xplane_version=12, home=(39.6766, -104.9619, 1640.0))
        self.indices = sorted(p.index for p in self.link.plan)
        self.now_s = 0.0
        self.replies = 0
        self.crashes = []

    def send(self, datagrams):
        for data in datagrams:
            self._decode(data)
            self.now_s += 0.005
            try:
                self.link._on_datagram(data, ("127.0.0.1", 49000), self.now_s)
                state = self.link.poll(self.now_s)
            except Exception as exc:    # noqa: BLE001  (the crash is what we look for)
                self.crashes.append(f"link: {type(exc).__name__}: {exc} on {data[:48].hex()}")
                continue
            self.crashes += [f"state {p} on {data[:48].hex()}" for p in non_finite(state)]
        self._discard_replies()

    def _decode(self, data):
        for decoder in PURE_DECODERS:
            try:
                decoder(data)
            except xp.XPlaneProtocolError:
                pass
            except Exception as exc:    # noqa: BLE001
                self.crashes.append(f"{decoder.__name__}: {type(exc).__name__}: {exc} on {data[:48].hex()}")

    def _discard_replies(self):
        while True:
            try:
                self.sink.recv(65536)
                self.replies += 1
            except BlockingIOError:
                return

    def close(self):
        self.link.close()
        self.sink.close()


def non_finite(state):
    """The state's numbers that are NaN or infinite (a link must not pass those on to a plant)."""
    bad = []
    for name in ("pos_ned_m", "vel_ned_m_s", "accel_ned_m_s2", "quat_wxyz", "euler_rad", "omega_body_rad_s",
                 "specific_force_body_m_s2", "lat_deg", "lon_deg", "alt_msl_m", "agl_m", "sim_time_s"):
        value = getattr(state, name, None)
        values = value if isinstance(value, (tuple, list)) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            bad.append(f"{name}={value}")
    return bad


# Datagram decoders a fuzz run can name: name -> callable(datagram) raising only its protocol error.
DECODERS = {}


def register_decoder(name, decode, protocol_error):
    """A CAN (DroneCAN) frame decoder, say: fuzzed like the X-Plane one, by name."""
    DECODERS[name] = (decode, protocol_error)
