"""MAVLink 2 signing, over real sockets against a running autopilot unless said otherwise.

- SETUP_SIGNING from a peer on the network is refused with a STATUSTEXT (UDP and TCP); from this
  computer it turns signing on: unsigned commands are then ignored, signed ones answered, the
  vehicle's own packets signed; the key survives a restart (file mode 0600); a wrong key is refused;
  an all-zero key turns signing off.
- 1,200 packets that must not be served, each a COMMAND_LONG that would be ACKed: forged signatures
  (half with timestamps ten minutes ahead), a wrong key, validly signed but five minutes ahead,
  unsigned, and replays of packets the vehicle accepted, from a new UDP source port and a new TCP
  connection, before and after a restart: none is answered, and a valid packet after each batch is.
- The vehicle's timestamps follow the clock: a signed GCS joining later accepts its packets; in
  process with a simulated clock, one joining two minutes late does too, and a crash (no clean stop)
  neither lets the vehicle's timestamp go back nor lets an accepted packet be replayed.
"""
import os
import socket
import stat
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from firmware_sim.links import Framer
from firmware_sim.signing import Signing, frame_timestamp, signing_timestamp
from tests.conftest import start_stack
from tests.mavclient import Client

M = mavutil.mavlink
KEY = bytes(range(1, 33))
WRONG_KEY = bytes([9] * 32)
SIGNED_FLAG = 0x01           # MAVLink 2 incompat_flags: a signature follows
ATTACK = M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES      # ACKed when served: an accepted packet shows
SYNC = M.MAV_CMD_GET_HOME_POSITION                     # a valid command after a batch
BATCH = 25                   # packets between two SYNCs (well inside a UDP socket's buffer)
GCS_LINK_ID = 3


class Signer:
    """Packs COMMAND_LONGs from 250/190 as a GCS would, signed with `key` on link `link_id`, with
    timestamps from the clock (max(last + 1, now)) unless given (a given one is not remembered)."""

    def __init__(self, key, sysid, link_id=GCS_LINK_ID):
        self.mav = mavlink2.MAVLink(None, srcSystem=250, srcComponent=190)
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = key is not None
        self.mav.signing.link_id = link_id
        self.sysid = sysid
        self.last = 0

    def command(self, command, timestamp=None):
        if timestamp is None:
            timestamp = self.last = max(self.last + 1, signing_timestamp(time.time()))
        self.mav.signing.timestamp = timestamp
        msg = mavlink2.MAVLink_command_long_message(self.sysid, 1, command, 0, 0, 0, 0, 0, 0, 0, 0)
        return bytes(msg.pack(self.mav))


def answered(client, signer, frames, batch=BATCH):
    """Send `frames` in batches, each followed by a valid signed SYNC; the number of ATTACK commands
    the vehicle answered. Every SYNC must be answered (the link works, the batch was read)."""
    served = 0
    for start in range(0, len(frames), batch):
        for frame in frames[start:start + batch]:
            client.conn.write(frame)
        client.conn.write(signer.command(SYNC))
        while True:
            ack = client.recv("COMMAND_ACK", 5)
            assert ack is not None, "a valid signed command after a batch was not answered"
            if ack.command == SYNC:
                break
            served += ack.command == ATTACK
    return served


def forged(frame):
    """The frame with its 6 signature bytes replaced."""
    return frame[:-6] + os.urandom(6)


def network_address():
    """This computer's address on its network (not loopback): where a stranger's packets come from."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(("203.0.113.1", 9))        # no packet is sent: the route names our address
        address = probe.getsockname()[0]
    finally:
        probe.close()
    assert not address.startswith("127."), "this computer needs a non-loopback IPv4 address for the test"
    return address


def stranger_refused(sock, frame, target=None, timeout=3.0):
    """Send a SETUP_SIGNING from a socket on the network address (to `target` if UDP); the
    STATUSTEXT on signing it gets back."""
    parser = mavlink2.MAVLink(None)
    sock.settimeout(0.2)
    deadline = time.monotonic() + timeout
    if target:
        sock.sendto(frame, target)
    else:
        sock.sendall(frame)
    while time.monotonic() < deadline:
        try:
            data = sock.recv(65536)
        except socket.timeout:
            continue
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "STATUSTEXT" and "Signing" in msg.text:
                return msg.text
    return None


def setup_signing_frame(sysid, key):
    mav = mavlink2.MAVLink(None, srcSystem=250, srcComponent=190)
    return bytes(mavlink2.MAVLink_setup_signing_message(sysid, 1, list(key), 0).pack(mav))


def test_setup_signing_from_this_computer_only_then_enforced_persisted_and_cleared(tmp_path):
    stack = start_stack(str(tmp_path), offset=35)
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        sysid = gcs.target[0]
        here = network_address()
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        udp.bind((here, 0))
        tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        tcp.bind((here, 0))
        tcp.connect(("127.0.0.1", 5760 + 10 * stack.offset))
        try:
            for sock, target in ((udp, ("127.0.0.1", 18570 + stack.offset)), (tcp, None)):
                text = stranger_refused(sock, setup_signing_frame(sysid, WRONG_KEY), target)
                assert text is not None and text.startswith("Signing setup refused"), \
                    f"SETUP_SIGNING from {here} over {sock.type!r}: {text}"
        finally:
            udp.close()
            tcp.close()
        assert gcs.command(ATTACK).result == M.MAV_RESULT_ACCEPTED, "a stranger's SETUP_SIGNING turned signing on"

        gcs.mav.setup_signing_send(sysid, 1, list(KEY), 0)
        assert gcs.recv("STATUSTEXT", 3, lambda m: "Signing enabled" in m.text) is not None
        # Unsigned commands are now refused without an answer...
        assert gcs.command(ATTACK, timeout=1.5) is None
        # ...while a client with the key is answered, and the vehicle signs what it sends.
        gcs.conn.setup_signing(KEY, sign_outgoing=True)
        assert gcs.command(ATTACK).result == M.MAV_RESULT_ACCEPTED
        hb = gcs.recv("HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1)
        assert hb.get_msgbuf()[2] & SIGNED_FLAG, "the vehicle's HEARTBEAT is not signed"
    finally:
        gcs.close()
        stack.stop()
    key_file = os.path.join(tmp_path, "params", f"rover-{stack.sysid()}.json.signing")
    assert stat.S_IMODE(os.stat(key_file).st_mode) == 0o600
    stack = start_stack(str(tmp_path), offset=35)
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        assert gcs.command(ATTACK, timeout=1.5) is None, "the key did not survive the restart"
        gcs.conn.setup_signing(WRONG_KEY, sign_outgoing=True)      # a wrong key: refused like no key at all
        assert gcs.command(ATTACK, timeout=1.5) is None
        gcs.conn.setup_signing(KEY, sign_outgoing=True)
        assert gcs.command(ATTACK).result == M.MAV_RESULT_ACCEPTED
        gcs.mav.setup_signing_send(gcs.target[0], 1, [0] * 32, 0)
        gcs.conn.disable_signing()           # the answer comes unsigned
        assert gcs.recv("STATUSTEXT", 3, lambda m: "Signing disabled" in m.text) is not None
        assert gcs.command(ATTACK).result == M.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()
        stack.stop()


def _replays_refused(urls, signer, frames, when):
    """Each URL a client of its own (a new UDP source port, a new TCP connection): none of the
    captured frames is served."""
    for url in urls:
        attacker = Client(url)
        try:
            assert answered(attacker, signer, frames) == 0, f"replays over {url}{when} were served"
        finally:
            attacker.close()


def test_forged_wrong_key_future_and_replayed_packets_are_never_served(tmp_path):
    stack = start_stack(str(tmp_path), offset=36)
    udp_url, tcp_url = f"udpout:127.0.0.1:{18570 + stack.offset}", stack.tcp_url()
    gcs = Client(udp_url)
    listener = None
    try:
        for _ in range(20):                 # until its GCS port is open: signing off, an answer
            gcs.conn.write(Signer(None, 0).command(SYNC))
            if gcs.recv("COMMAND_ACK", 0.5) is not None:
                break
        else:
            raise AssertionError("the vehicle never answered an unsigned command before signing")
        sysid = stack.sysid()
        gcs.mav.setup_signing_send(sysid, 1, list(KEY), 0)
        assert gcs.recv("STATUSTEXT", 3, lambda m: "Signing enabled" in m.text) is not None
        enabled_at = time.time()
        signer = Signer(KEY, sysid)
        accepted = [signer.command(ATTACK) for _ in range(100)]
        # One batch: a SYNC between them would be newer than the rest, which would then be stale.
        assert answered(gcs, signer, accepted, batch=100) == 100, "validly signed commands were not all answered"

        _replays_refused((udp_url, tcp_url), signer, accepted, "")     # a new source port, a new connection

        now = signing_timestamp(time.time())
        attacks = {
            "forged signature": [forged(signer.command(ATTACK)) for _ in range(150)],
            # A forged packet far in the future must not move the stream: the SYNCs after it are served.
            "forged, 10 min ahead": [forged(signer.command(ATTACK, now + 60_000_000 + i)) for i in range(150)],
            "wrong key": [Signer(WRONG_KEY, sysid).command(ATTACK) for _ in range(300)],
            "valid, 5 min ahead": [Signer(KEY, sysid).command(ATTACK, now + 30_000_000 + i) for i in range(100)],
            "unsigned": [Signer(None, sysid).command(ATTACK) for _ in range(100)],
        }
        for what, frames in attacks.items():
            assert answered(gcs, signer, frames) == 0, f"{what} packets were served"

        # A signed GCS joining now accepts the vehicle's packets: their timestamps are the clock's.
        listener = Client(stack.gcs_url())
        listener.conn.setup_signing(KEY, sign_outgoing=True)
        hb = listener.recv("HEARTBEAT", 5, lambda m: m.get_srcComponent() == 1)
        assert hb is not None and listener.mav.signing.goodsig_count > 0, "a late signed GCS refused the vehicle"
        lag_s = (signing_timestamp(time.time()) - frame_timestamp(hb.get_msgbuf())) / 1e5
        assert -1.0 < lag_s < 1.0, f"the vehicle's timestamp is {lag_s:.2f} s behind the clock " \
                                   f"{time.time() - enabled_at:.1f} s after signing was set up"
        last_before_restart = frame_timestamp(hb.get_msgbuf())
    finally:
        gcs.close()
        if listener:
            listener.close()
        stack.stop()

    stack = start_stack(str(tmp_path), offset=36)
    try:
        _replays_refused((udp_url, tcp_url), signer, accepted, " after a restart")
        listener = Client(stack.gcs_url())
        listener.conn.setup_signing(KEY, sign_outgoing=True)
        hb = listener.recv("HEARTBEAT", 5, lambda m: m.get_srcComponent() == 1)
        assert hb is not None and frame_timestamp(hb.get_msgbuf()) > last_before_restart
        listener.close()
    finally:
        stack.stop()


def _parsed(frames):
    parser = mavlink2.MAVLink(None)
    return [m for f in frames for m in parser.parse_buffer(f)]


def test_simulated_clock_a_gcs_two_minutes_late_and_a_crash(tmp_path):
    """In process, the vehicle's Signing and Framer on a simulated clock."""
    clock = [1.7e9]
    path = os.path.join(tmp_path, "rover-1.json.signing")
    signing = Signing(path, log=lambda text: None, clock=lambda: clock[0])
    signing.setup(KEY, 0)
    framer = Framer(1, signing)
    heartbeat = mavlink2.MAVLink_heartbeat_message(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
    for _ in range(1000):                       # the vehicle's first ten seconds at 100 packets a second
        framer.frame(heartbeat)
        clock[0] += 0.01
    clock[0] += 120.0                           # two minutes on, a signed GCS joins
    gcs = mavlink2.MAVLink(None)
    gcs.signing.secret_key = KEY
    gcs.signing.timestamp = signing_timestamp(clock[0])
    assert gcs.parse_buffer(framer.frame(heartbeat))[0].get_type() == "HEARTBEAT"
    assert gcs.signing.goodsig_count == 1

    signer = Signer(KEY, 1)
    commands = [signer.command(ATTACK, signing_timestamp(clock[0]) + i) for i in range(10)]
    assert all(signing.accept(m) for m in _parsed(commands))
    sent = frame_timestamp(framer.frame(heartbeat))
    # A crash: no clean stop. The restarted vehicle's clock even reads earlier than before.
    clock[0] -= 30.0
    restarted = Signing(path, log=lambda text: None, clock=lambda: clock[0])
    assert not any(restarted.accept(m) for m in _parsed(commands)), "a replay after a crash was accepted"
    assert frame_timestamp(Framer(1, restarted).frame(heartbeat)) > sent, "the vehicle's timestamp went back"
