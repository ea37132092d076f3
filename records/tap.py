"""The tap transport: copies of every packet (and ground-truth samples) sent to the recorder over
loopback UDP, several per datagram.

A datagram is a header (b"RT", version u8, datagram sequence number u32, so that the recorder can
count datagrams the kernel dropped) and records. A record is a fixed header, the link name and the
payload:

    kind u8 (0 packet, 1 truth) | sysid u8 | direction u8 (0 in, 1 out) | link name length u8 |
    simulated time i64 [us] | wall time i64 [us since the epoch] | payload length u16 | link | payload

Directions are always the vehicle's: "out" is what its autopilot sent. A sender never blocks and
never raises: when the recorder is gone or its buffer is full, the records are dropped and counted.
"""
import socket
import struct
import time

DATAGRAM = struct.Struct("<2sBI")
MAGIC = b"RT"
VERSION = 1
RECORD = struct.Struct("<BBBBqqH")
KIND_PACKET = 0
KIND_TRUTH = 1
DIRECTIONS = ("in", "out")
DIRECTION_CODES = {"in": 0, "out": 1}
MAX_DATAGRAM = 60000               # below the 65507-byte UDP limit, header included
MAX_PAYLOAD = 32768                # longer payloads travel as several records
BATCH_BYTES = 49152                # send when this much is queued ...
BATCH_AGE_US = 100000              # ... or when the oldest record waited this long (wall clock)
# Ground truth sample: position NED [m], velocity NED [m/s], attitude quaternion w x y z, battery 0..1.
TRUTH = struct.Struct("<11d")
TRUTH_FIELDS = ("north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "qw", "qx", "qy", "qz",
                "battery_remaining")


def parse_address(text):
    """'HOST:PORT' -> (host, port); ValueError with a readable reason otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, e.g. 127.0.0.1:14999, got {text!r}")
    return host, int(port)


def decode(datagram):
    """(datagram sequence number, records) of one datagram; a record is
    (kind, sysid, direction name, link, sim_us, wall_us, payload). ValueError if it is not ours."""
    if len(datagram) < DATAGRAM.size:
        raise ValueError("short tap datagram")
    magic, version, seq = DATAGRAM.unpack_from(datagram)
    if magic != MAGIC or version != VERSION:
        raise ValueError(f"not a tap datagram (magic {magic!r}, version {version})")
    pos, end = DATAGRAM.size, len(datagram)
    out = []
    while end - pos >= RECORD.size:
        kind, sysid, direction, name_len, sim_us, wall_us, length = RECORD.unpack_from(datagram, pos)
        pos += RECORD.size
        link = datagram[pos:pos + name_len].decode("ascii", "replace")
        pos += name_len
        out.append((kind, sysid, DIRECTIONS[direction & 1], link, sim_us, wall_us, datagram[pos:pos + length]))
        pos += length
    return seq, out


class TapSender:
    """Batches tap records into datagrams to the recorder.

    `links`: link names to send (None: all). Broadcasts: links tap "out" once per destination peer
    with the same bytes object; only the first is sent, so a packet is recorded once per link.
    A datagram leaves when BATCH_BYTES are queued or its oldest record is BATCH_AGE_US old: a few
    sendto calls per second instead of several per control cycle.
    """

    def __init__(self, address, sysid, sim_time_s, links=None):
        self.address = address
        self.sysid = sysid
        self.sim_time_s = sim_time_s          # callable: the sender's simulated time [s]
        self.links = set(links) if links is not None else None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.setblocking(False)
        self.sock.connect(address)           # connected: a recorder that is gone shows as ECONNREFUSED
        self.pending = []
        self.pending_bytes = 0
        self.oldest_wall_us = 0
        self.names = {}                      # link name -> its bytes
        self.last_out = {}
        self.seq = 0
        self.sent = 0
        self.dropped = 0

    def __call__(self, link, direction, data):
        if direction == "out":
            if data is self.last_out.get(link):
                return                       # the same broadcast, to another peer of this link
            self.last_out[link] = data
        if self.links is not None and link not in self.links:
            return
        self.add(KIND_PACKET, self.sysid, DIRECTION_CODES[direction], link, data)

    def add(self, kind, sysid, direction, link, payload, sim_us=None):
        """Queue one record (the hot path: a few microseconds, no system call)."""
        wall_us = time.time_ns() // 1000
        if sim_us is None:
            sim_us = int(self.sim_time_s() * 1e6 + 0.5)
        name = self.names.get(link)
        if name is None:
            name = self.names[link] = link.encode()
        if len(payload) > MAX_PAYLOAD:                # a 64 KiB TCP read: pieces of one stream
            for start in range(0, len(payload), MAX_PAYLOAD):
                self.add(kind, sysid, direction, link, payload[start:start + MAX_PAYLOAD], sim_us)
            return
        record = RECORD.pack(kind, sysid, direction, len(name), sim_us, wall_us, len(payload)) + name + payload
        if self.pending_bytes + len(record) > MAX_DATAGRAM:
            self.flush()
        if not self.pending:
            self.oldest_wall_us = wall_us
        self.pending.append(record)
        self.pending_bytes += len(record)
        if self.pending_bytes >= BATCH_BYTES or wall_us - self.oldest_wall_us >= BATCH_AGE_US:
            self.flush()

    def flush(self):
        if not self.pending:
            return
        datagram = DATAGRAM.pack(MAGIC, VERSION, self.seq) + b"".join(self.pending)
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        count = len(self.pending)
        self.pending.clear()
        self.pending_bytes = 0
        try:
            self.sock.send(datagram)
            self.sent += count
        except OSError:          # recorder gone (ECONNREFUSED) or its buffer full (EAGAIN): drop
            self.dropped += count

    def close(self):
        self.flush()
        self.sock.close()
