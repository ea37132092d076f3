"""GCS-facing MAVLink links: UDP to QGC/MAVProxy (14550), UDP to MAVSDK (14540+i), TCP server
(5760+10i). Each peer gets its own parser, so a malformed or truncated datagram from one client
cannot corrupt another's stream. All links share one framer: a broadcast is packed once and the
same bytes go to every peer (one sequence counter for the component, as a router would see it).

Telemetry costs nothing while nobody listens: the autopilot builds its streams only once a client
has spoken on some link (QGroundControl, MAVProxy, MAVSDK and our planner heartbeat back as soon as
they hear the vehicle) or a recorder is attached; until then it sends its HEARTBEAT alone, to the
ports clients listen on (14550, 14540+i), so they can find it. Once streams flow they go to the
default remote and to every peer heard from, as PX4 does.
"""
import socket
import time

PEER_SILENCE_S = 10.0        # a UDP link whose peers are all this silent (wall clock) has no listener

from pymavlink.dialects.v20 import common as mavlink


def _parser():
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True      # bad frames become BAD_DATA messages instead of exceptions
    return mav


class Framer:
    """Packs messages from sysid/1 with a running sequence number (signed when signing is on)."""

    def __init__(self, sysid, signing=None):
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.signing = signing
        if signing:
            signing.configure(self.mav, outgoing=True)

    def frame(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return data


class Peer:
    """One remote endpoint: where replies go, with its own parser (which checks signatures)."""

    def __init__(self, link, address):
        self.link = link
        self.address = address
        self.parser = _parser()
        if link.framer.signing:
            link.framer.signing.configure(self.parser)

    def send(self, msg):
        self.link.write(self, self.link.framer.frame(msg))


class UdpLink:
    def __init__(self, name, bind_addr, default_remote, framer):
        self.name = name
        self.framer = framer
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind_addr)
        self.sock.setblocking(False)
        self.default = Peer(self, default_remote)
        self.tap = None             # callable(link_name, "in" | "out", raw bytes): the recorder's copy
        self.peers = {default_remote: self.default}
        self.heard = {}             # address -> wall time the peer last sent us something
        self.bad_frames = 0

    def fileno(self):
        return self.sock.fileno()

    def write(self, peer, data):
        if self.tap:
            self.tap(self.name, "out", data)
        try:
            self.sock.sendto(data, peer.address)
        except OSError:
            pass      # nobody listening yet; UDP telemetry is fire-and-forget

    def listened(self, now_wall) -> bool:
        """Whether a peer has been heard within PEER_SILENCE_S."""
        heard = self.heard
        return bool(heard) and now_wall - max(heard.values()) < PEER_SILENCE_S

    def broadcast_bytes(self, data):
        for peer in self.peers.values():
            self.write(peer, data)

    def receive(self):
        """Yield (peer, message) for every datagram waiting."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            peer = self.peers.get(addr)
            if peer is None:
                if len(self.peers) >= 16:
                    continue       # refuse to track unbounded peers
                peer = self.peers[addr] = Peer(self, addr)
            self.heard[addr] = time.monotonic()
            if self.tap:
                self.tap(self.name, "in", data)
            for msg in _parse(peer, data, self):
                yield peer, msg

    def close(self):
        self.sock.close()


class TcpServerLink:
    def __init__(self, name, bind_addr, framer):
        self.name = name
        self.framer = framer
        self.server = socket.create_server(bind_addr)
        self.server.setblocking(False)
        self.clients = {}          # socket -> Peer
        self.tap = None
        self.bad_frames = 0

    def write(self, peer, data):
        if self.tap:
            self.tap(self.name, "out", data)
        try:
            peer.address.sendall(data)
        except OSError:
            self._drop(peer.address)

    def listened(self, now_wall=None) -> bool:
        return bool(self.clients)

    def broadcast_bytes(self, data):
        for peer in list(self.clients.values()):
            self.write(peer, data)

    def accept(self):
        try:
            conn, _ = self.server.accept()
        except OSError:
            return None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(True)
        conn.settimeout(0.5)       # a stuck client must not stall the autopilot for long
        self.clients[conn] = Peer(self, conn)
        return conn

    def receive_from(self, conn):
        peer = self.clients.get(conn)
        if peer is None:
            return
        try:
            conn.setblocking(False)
            data = conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        finally:
            if conn in self.clients:
                conn.settimeout(0.5)
        if not data:
            self._drop(conn)
            return
        if self.tap:
            self.tap(self.name, "in", data)
        yield from ((peer, m) for m in _parse(peer, data, self))

    def _drop(self, conn):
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
        if link.framer.signing:
            link.framer.signing.configure(peer.parser)
        return []
    good = []
    for m in msgs:
        if m.get_type() == "BAD_DATA":
            link.bad_frames += 1
        else:
            good.append(m)
    return good
