"""GCS-facing MAVLink links: UDP to QGC/MAVProxy (14550), UDP to MAVSDK (14540+i), TCP server
(5760+10i). Each peer gets its own parser, so a malformed or truncated datagram from one client
cannot corrupt another's stream. All links share one framer: a broadcast is packed once and the
same bytes go to every peer (one sequence counter for the component, as a router would see it).

Telemetry costs nothing while nobody listens: the autopilot builds its streams only while a client
is there, and otherwise sends its HEARTBEAT alone, to the ports clients listen on (14550, 14540+i),
so they can find it. A client is there when it has spoken lately (QGroundControl, MAVProxy, MAVSDK
and our planner heartbeat back as soon as they hear the vehicle), when a recorder is attached, or
when the default remote takes our HEARTBEATs: a passive listener (`udpin:` that never sends) gets
the streams too. Nobody bound there shows as an ICMP port-unreachable, which Linux reports on an
unconnected socket with IP_RECVERR; a remote that never answers with ICMP counts as listening, so
the fallback is PX4's behaviour. Once streams flow they go to the default remote and to every peer
heard from, as PX4 does.
"""
import ipaddress
import math
import socket
import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from .link_quality import LinkQuality
from .saturate import saturate

MAX_UDP_PEERS = 16           # clients a UDP link sends to at once (the quietest makes room for a new one)
PEER_SILENCE_S = 10.0        # a UDP link whose peers are all this silent (wall clock) has no listener
IP_RECVERR = getattr(socket, "IP_RECVERR", 11)   # Linux value; Python does not export it
ICMP_SETTLE_S = 0.05         # a HEARTBEAT not bounced within this long reached a bound socket
UDP_PEER_EXPIRY_S = 30.0     # a client silent this long is forgotten (the default remote stays)
# Work per wake-up for one link, so a flood of valid frames cannot starve the flight loop: about a
# millisecond of message handling, after which the plant and the other links get their turn.
UDP_DATAGRAMS_PER_WAKE = 32
TCP_BYTES_PER_WAKE = 4096
TCP_BACKLOG_BYTES = 1 << 20  # a TCP client this far behind (seconds of telemetry) has stopped reading


class PortInUse(OSError):
    """A port of this vehicle is bound by another process: said with the port and what it is for."""


def bind_or_explain(sock, addr, what):
    try:
        sock.bind(addr)
    except OSError as exc:
        sock.close()
        raise PortInUse(exc.errno, f"{what}: {addr[0]}:{addr[1]} is in use by another process "
                                   f"(another stack on these ports? give this one its own --instance-offset)") from exc


def _parser():
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True      # bad frames become BAD_DATA messages instead of exceptions
    return mav


class Framer:
    """Packs messages from sysid/1 with a running sequence number (signed when signing is on)."""

    def __init__(self, sysid, signing=None):
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.signing = signing
        self.on_saturated = None       # callable(message type, [field names]) after a saturated pack
        if signing:
            signing.configure(self.mav)

    def frame(self, msg) -> bytes:
        if self.mav.signing.sign_outgoing:      # the clock's time, not pymavlink's count (signing.py)
            self.mav.signing.timestamp = self.signing.next_timestamp()
        try:
            data = msg.pack(self.mav)
        except (struct.error, OverflowError, TypeError, ValueError):
            fields = saturate(msg)              # a field out of its wire type's range: the nearest value
            data = msg.pack(self.mav)
            if self.on_saturated is not None:
                self.on_saturated(msg.get_type(), fields)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return data


class Peer:
    """One remote endpoint: where replies go, with its own parser. `local`: it is on this computer
    (a loopback address), the only kind of peer trusted with SETUP_SIGNING."""

    def __init__(self, link, address, host):
        self.link = link
        self.address = address
        self.local = _is_loopback(host)
        self.quality = LinkQuality()
        self.parser = _parser()

    def send(self, msg):
        self.link.write(self, self.link.framer.frame(msg))

    def send_important(self, msg):
        """A transfer handshake (mission, parameter): as many copies as the link's loss needs."""
        data = self.link.framer.frame(msg)
        for _ in range(self.quality.copies()):
            self.link.write(self, data)

    def send_if_lossy(self, msg):
        """Copies of a message that only a lossy link needs again (a repeated final MISSION_ACK)."""
        copies = self.quality.copies()
        if copies > 1:
            data = self.link.framer.frame(msg)
            for _ in range(copies):
                self.link.write(self, data)

    def send_extra_copies(self, msg):
        """More copies of a reply that already went out once (a broadcast PARAM_VALUE)."""
        extra = self.quality.copies() - 1
        if extra:
            data = self.link.framer.frame(msg)
            for _ in range(extra):
                self.link.write(self, data)


class UdpLink:
    def __init__(self, name, bind_addr, default_remote, framer):
        self.name = name
        self.framer = framer
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bind_or_explain(self.sock, bind_addr, f"the {name} link (UDP)")
        self.sock.setblocking(False)
        self.default = Peer(self, default_remote, default_remote[0])
        self.tap = None             # callable(link_name, "in" | "out", raw bytes): the recorder's copy
        self.peers = {default_remote: self.default}
        self.heard = {}             # address -> wall time the peer last sent us something
        self.bad_frames = 0
        try:
            self.sock.setsockopt(socket.IPPROTO_IP, IP_RECVERR, 1)
            self.reports_refusals = True
        except OSError:
            self.reports_refusals = False
        self.probed_at = -math.inf      # wall time of the last HEARTBEAT to the default remote
        self.refused_at = -math.inf     # wall time the default remote last bounced a datagram
        self.default_takes = False      # as of the last settled HEARTBEAT

    def fileno(self):
        return self.sock.fileno()

    def write(self, peer, data):
        if self.tap:
            self.tap(self.name, "out", data)
        for _ in range(2):
            try:
                self.sock.sendto(data, peer.address)
                return
            except ConnectionRefusedError:
                self._read_refusals()     # an earlier datagram bounced, and this one was not sent
            except OSError:
                return    # nobody listening yet; UDP telemetry is fire-and-forget

    def heartbeat_going(self, now_wall):
        """A HEARTBEAT goes out next: it probes whether the default remote has a listener (the
        previous one is settled first, so its bounce cannot be taken for this one's)."""
        self._read_refusals()
        self._settle(now_wall)
        self.probed_at = now_wall

    def listened(self, now_wall) -> bool:
        """Whether a peer has been heard within PEER_SILENCE_S or the default remote takes our
        HEARTBEATs."""
        heard = self.heard
        if heard and now_wall - max(heard.values()) < PEER_SILENCE_S:
            return True
        self._read_refusals()
        self._settle(now_wall)
        return self.default_takes

    def _settle(self, now_wall):
        if self.refused_at >= self.probed_at:
            self.default_takes = False            # something bounced since the last HEARTBEAT
        elif now_wall - self.probed_at > ICMP_SETTLE_S:
            self.default_takes = True             # it went out and nothing came back

    def _read_refusals(self):
        """Drain the socket's error queue: note when the default remote bounced a datagram."""
        if not self.reports_refusals:
            return
        while True:
            try:
                _, _, _, address = self.sock.recvmsg(64, 512, socket.MSG_ERRQUEUE)
            except OSError:
                return
            if address == self.default.address:
                self.refused_at = time.monotonic()
            elif address in self.peers:           # a client that went away: forget it
                del self.peers[address]
                self.heard.pop(address, None)

    def expire_peers(self, now_wall):
        """Forget the clients silent for UDP_PEER_EXPIRY_S: they get no more telemetry."""
        for address, heard_at in list(self.heard.items()):
            if now_wall - heard_at > UDP_PEER_EXPIRY_S and address != self.default.address:
                self.peers.pop(address, None)
                del self.heard[address]

    def _forget_quietest(self):
        """Room for a new client in a full peer table: forget the peer heard from longest ago (the
        default remote stays: it is where clients are expected)."""
        others = [a for a in self.peers if a != self.default.address]
        if others:
            quietest = min(others, key=lambda a: self.heard.get(a, -math.inf))
            del self.peers[quietest]
            self.heard.pop(quietest, None)

    def broadcast_bytes(self, data):
        for peer in tuple(self.peers.values()):
            self.write(peer, data)

    def receive(self):
        """Yield (peer, message) for the datagrams waiting, at most UDP_DATAGRAMS_PER_WAKE of them: a
        flood waits for the next wake-up, after the plant has had its turn."""
        for _ in range(UDP_DATAGRAMS_PER_WAKE):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                self._read_refusals()     # a datagram of ours bounced; the socket still works
                continue
            except OSError:
                return
            peer = self.peers.get(addr)
            if peer is None:
                if len(self.peers) >= MAX_UDP_PEERS:
                    self._forget_quietest()
                peer = self.peers[addr] = Peer(self, addr, addr[0])
            self.heard[addr] = time.monotonic()
            if self.tap:
                self.tap(self.name, "in", data)
            for msg in _parse(peer, data, self):
                peer.quality.observe((msg.get_srcSystem(), msg.get_srcComponent()), msg.get_seq())
                yield peer, msg

    def close(self):
        self.sock.close()


class TcpServerLink:
    def __init__(self, name, bind_addr, framer):
        self.name = name
        self.framer = framer
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)      # past TIME_WAIT, not a live server
        bind_or_explain(self.server, bind_addr, f"the {name} link (TCP)")
        self.server.listen()
        self.server.setblocking(False)
        self.clients = {}          # socket -> Peer
        self.unsent = {}           # socket -> bytes its client has not taken yet
        self.tap = None
        self.bad_frames = 0

    def write(self, peer, data):
        """Never waits: what the client's socket cannot take now waits in its backlog, and a client
        that stops reading for good is dropped rather than stalling the autopilot."""
        if self.tap:
            self.tap(self.name, "out", data)
        conn = peer.address
        backlog = self.unsent.get(conn)
        if backlog is not None:
            backlog += data
            if len(backlog) > TCP_BACKLOG_BYTES:
                self._drop(conn)
            else:
                self._flush(conn)
            return
        try:
            sent = conn.send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(conn)
            return
        if sent < len(data):
            self.unsent[conn] = bytearray(data[sent:])

    def _flush(self, conn):
        backlog = self.unsent[conn]
        try:
            sent = conn.send(backlog)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(conn)
            return
        del backlog[:sent]
        if not backlog:
            del self.unsent[conn]

    def listened(self, now_wall=None) -> bool:
        return bool(self.clients)

    def broadcast_bytes(self, data):
        for peer in list(self.clients.values()):
            self.write(peer, data)

    def accept(self):
        try:
            conn, (peer_host, *_) = self.server.accept()
        except OSError:
            return None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        self.clients[conn] = Peer(self, conn, peer_host)
        return conn

    def receive_from(self, conn):
        peer = self.clients.get(conn)
        if peer is None:
            return
        if conn in self.unsent:
            self._flush(conn)
        try:
            data = conn.recv(TCP_BYTES_PER_WAKE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(conn)
            return
        if self.tap:
            self.tap(self.name, "in", data)
        for msg in _parse(peer, data, self):
            peer.quality.observe((msg.get_srcSystem(), msg.get_srcComponent()), msg.get_seq())
            yield peer, msg

    def _drop(self, conn):
        self.unsent.pop(conn, None)
        if self.clients.pop(conn, None) is not None:
            try:
                conn.close()
            except OSError:
                pass

    def close(self):
        for conn in list(self.clients):
            self._drop(conn)
        self.server.close()


def all_peers(links, tcp):
    for link in links:
        yield from link.peers.values()
    yield from tcp.clients.values()


def _parse(peer, data, link):
    try:
        msgs = peer.parser.parse_buffer(data) or []
    except Exception:       # pymavlink raises on some malformed input even in robust mode
        link.bad_frames += 1
        peer.parser = _parser()
        return []
    good = []
    for m in msgs:
        if m.get_type() == "BAD_DATA":
            link.bad_frames += 1
        else:
            good.append(m)
    signing = link.framer.signing
    if signing is not None and signing.key is not None:     # one test per datagram while signing is off
        good = [m for m in good if signing.accept(m)]
    return good


def _is_loopback(host):
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"
