"""Input meant to break a process, over real sockets: nothing a peer sends ends the autopilot or the
world, and a refusal says why.

- more malformed frames than SYS_STATUS's uint16 counter holds: the counter saturates, the vehicle
  keeps answering;
- COMMAND_LONG / COMMAND_INT with extreme values for every command the vehicle handles (and some it
  does not): each is answered by a COMMAND_ACK, and what was stored (a parameter, home) is unchanged
  unless the ACK accepted it; DO_SET_HOME at 3,000 km is DENIED and not kept;
- a stranger on a vehicle's plant port (the PX4 simulator link) is refused while its autopilot is
  connected; the vehicle flies on;
- a second stack on the same ports refuses to start, naming the port; the first runs on;
- more UDP clients than the peer table holds: the newest still gets answers.
"""
import math
import multiprocessing
import socket
import threading
import time

from pymavlink import mavutil

from tests.conftest import second_stack_on_the_same_ports
from tests.mavclient import Client

M = mavutil.mavlink
EXTREMES = (math.nan, math.inf, -math.inf, 1e38, -1e38, 3e9, -3e9, 65536.0, -1.0, 0.0)


def _bad_frames(count):
    """Datagrams holding `count` MAVLink 2 frames with a wrong checksum, 200 to a datagram."""
    frame = bytes([0xFD, 9, 0, 0, 0, 250, 190, 0, 0, 0]) + bytes(9) + b"\x00\x00"
    per = 200
    return [frame * min(per, count - i) for i in range(0, count, per)]


def test_more_bad_frames_than_the_counter_holds_and_extreme_commands(stack_factory):
    stack = stack_factory(vehicles=("heli",), speedup="2")
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        gcs.wait_ready()
        ts, tc = gcs.target
        home = gcs.recv("HOME_POSITION", 5)
        assert home is not None
        gcs.mav.param_set_send(ts, tc, b"MPC_XY_CRUISE", 4.5, M.MAV_PARAM_TYPE_REAL32)
        assert gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == "MPC_XY_CRUISE").param_value == 4.5

        # Bad frames until the counter has passed 65535 (the vehicle parses what its socket keeps).
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        deadline, counted = time.monotonic() + 60, 0
        while counted < 0xFFFF and time.monotonic() < deadline:
            for datagram in _bad_frames(2_000):
                sock.sendto(datagram, ("127.0.0.1", 18570 + stack.offset))
            status = gcs.recv("SYS_STATUS", 0.1)
            counted = status.errors_comm if status is not None else counted
        for datagram in _bad_frames(20_000):
            sock.sendto(datagram, ("127.0.0.1", 18570 + stack.offset))
        sock.close()
        time.sleep(0.5)
        gcs.drain()
        status = gcs.recv("SYS_STATUS", 5)
        assert status is not None and status.errors_comm == 0xFFFF, \
            f"errors_comm {status and status.errors_comm} after more than 65,535 bad frames (want 65535)"

        # Every command the vehicle knows, and a few it does not, with each extreme in every param.
        commands = [M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_TAKEOFF,
                    M.MAV_CMD_DO_SET_HOME, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL,
                    M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_REPOSITION,
                    M.MAV_CMD_DO_ORBIT, M.MAV_CMD_CONDITION_YAW, M.MAV_CMD_INJECT_FAILURE,
                    M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_SET_ROI_LOCATION, M.MAV_CMD_MISSION_START,
                    M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_GET_HOME_POSITION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                    M.MAV_CMD_RUN_PREARM_CHECKS, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_DO_FOLLOW,
                    31000, 65535]
        unanswered = []
        for n, command in enumerate(commands):
            for value in EXTREMES:
                params = [value] * 7
                if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                    params[0] = 0.0                         # disarm only: the vehicle stays on the ground
                gcs.mav.command_long_send(ts, tc, command, 0, *params)
                if gcs.recv("COMMAND_ACK", 3, lambda m, c=command: m.command == c) is None:
                    unanswered.append(("COMMAND_LONG", command, value))
            gcs.mav.command_int_send(ts, tc, M.MAV_FRAME_GLOBAL_INT, command, 0, 0, *[math.nan] * 4,
                                     2**31 - 1, -2**31, math.inf)
            if gcs.recv("COMMAND_ACK", 3, lambda m, c=command: m.command == c) is None:
                unanswered.append(("COMMAND_INT", command))
        assert not unanswered, f"no COMMAND_ACK for {unanswered}"

        # Home 3,000 km up is refused and not kept; what was stored is as it was.
        gcs.drain()
        gcs.mav.command_long_send(ts, tc, M.MAV_CMD_GET_HOME_POSITION, 0, *[0.0] * 7)
        home = gcs.recv("HOME_POSITION", 3)
        ack = gcs.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, home.latitude * 1e-7, home.longitude * 1e-7, 3e6)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        gcs.drain()
        gcs.mav.command_long_send(ts, tc, M.MAV_CMD_GET_HOME_POSITION, 0, *[0.0] * 7)
        now = gcs.recv("HOME_POSITION", 3)
        assert now is not None and abs(now.altitude - home.altitude) < 1000, \
            f"home moved to {now.altitude / 1000:.0f} m"
        gcs.mav.param_request_read_send(ts, tc, b"MPC_XY_CRUISE", -1)
        assert gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == "MPC_XY_CRUISE").param_value == 4.5
        assert gcs.recv("GLOBAL_POSITION_INT", 3) is not None, "position telemetry stopped"
        assert stack.proc.poll() is None, stack.log()
        assert "Traceback" not in stack.log(), stack.log()
    finally:
        gcs.close()


def test_a_stranger_on_the_plant_port_is_refused_and_a_second_stack_names_the_port(stack_factory, tmp_path):
    stack = stack_factory(vehicles=("heli",), speedup="2", extra=("--plant-link", "mavlink"))
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        gcs.wait_ready()
        # A client on the plant port, with a burst of commands, then gone.
        intruder = socket.create_connection(("127.0.0.1", 4560 + stack.offset), timeout=2)
        ping = M.MAVLink(None, srcSystem=7, srcComponent=1)
        burst = b"".join(ping.command_long_encode(0, 0, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 0, 0, 0, 0, 0, 0)
                         .pack(ping) for _ in range(200))
        try:
            intruder.sendall(burst)
            intruder.settimeout(2)
            assert intruder.recv(65536) == b"", "the world talked to a second client on a connected plant port"
        except (ConnectionResetError, BrokenPipeError):
            pass
        intruder.close()
        gcs.drain()
        t0 = gcs.recv("ATTITUDE", 3).time_boot_ms
        time.sleep(1.0)
        gcs.drain()
        t1 = gcs.recv("ATTITUDE", 3).time_boot_ms
        assert t1 - t0 > 1000, "simulated time stopped after a stranger connected to the plant port"
        assert "refused a second connection" in stack.log()

        # A second stack on the very same ports: a clear refusal naming a port, the first flies on.
        # With the simulator link the world's plant port collides; on the internal plant the autopilot's own.
        _second_stack_refused(stack, tmp_path / "params2", ("--plant-link", "mavlink"), 4560 + stack.offset)
        _second_stack_refused(stack, tmp_path / "params3", (), 18570 + stack.offset)
        assert stack.proc.poll() is None
        assert gcs.recv("HEARTBEAT", 3) is not None
        assert "Traceback" not in stack.log(), stack.log()
    finally:
        gcs.close()


def _second_stack_refused(stack, param_dir, extra, port):
    out = second_stack_on_the_same_ports(stack, param_dir, extra, vehicles="heli")
    assert str(port) in out and "in use" in out, out


def test_more_udp_clients_than_the_peer_table_holds(stack_factory):
    stack = stack_factory(vehicles=("rover",), speedup="2")
    gcs = Client(stack.gcs_url())
    clients = []
    try:
        gcs.wait_heartbeat()
        ts, tc = gcs.target
        for n in range(24):               # each from a new source port, each asks for a parameter
            c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{18570 + stack.offset}", source_system=200 + n % 50,
                                           source_component=190, dialect="common")
            clients.append(c)
            c.mav.param_request_read_send(ts, tc, b"NAV_ACC_RAD", -1)
            reply = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
            assert reply is not None and reply.param_id == "NAV_ACC_RAD", f"client {n + 1} got no answer"
        assert stack.proc.poll() is None
    finally:
        for c in clients:
            c.close()
        gcs.close()


def _flood(port, stop, sent):
    """Valid frames as fast as the vehicle takes them: HEARTBEATs, parameter reads, unknown commands,
    from a client that reads what comes back (in a thread of its own, as a GCS would). Run in a
    process of its own, so the test's own GCS connection is not starved of the interpreter."""
    conn = socket.create_connection(("127.0.0.1", port), timeout=2)
    mav = M.MAVLink(None, srcSystem=77, srcComponent=190)
    burst = b"".join(
        mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)
        + mav.param_request_read_encode(0, 0, b"", i % 50).pack(mav)
        + mav.command_long_encode(0, 0, 31000, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
        for i in range(100))

    def read():
        try:
            while conn.recv(65536):
                pass
        except OSError:
            pass
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        while not stop.is_set():
            conn.sendall(burst)
            sent.value += 300
    except OSError:
        pass                        # dropped by the vehicle: the flood is over
    finally:
        conn.shutdown(socket.SHUT_RDWR)
        conn.close()
        reader.join(2)


def _steady_telemetry(gcs, messages=20):
    """Until GLOBAL_POSITION_INT has come at its 10 Hz for a while (its first seconds may be batched:
    the world learns only then that a client watches)."""
    deadline, steady, last = time.monotonic() + 20, 0, time.monotonic()
    while steady < messages:
        assert time.monotonic() < deadline, "no steady position telemetry"
        assert gcs.recv("GLOBAL_POSITION_INT", 3) is not None
        now = time.monotonic()
        steady = steady + 1 if now - last < 0.3 else 0
        last = now


def test_a_valid_frame_flood_on_the_tcp_port_does_not_stall_the_flight(stack_factory):
    stack = stack_factory(vehicles=("rover",), speedup="1")
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        processes = multiprocessing.get_context("fork")
        stop, sent = processes.Event(), processes.Value("q", 0)
        flooder = processes.Process(target=_flood, args=(5760 + 10 * stack.offset, stop, sent), daemon=True)
        _steady_telemetry(gcs)
        first = gcs.recv("GLOBAL_POSITION_INT", 3)
        wall0, gaps, last_wall, last = time.monotonic(), [], time.monotonic(), first
        flooder.start()
        while time.monotonic() - wall0 < 4.0:
            msg = gcs.recv("GLOBAL_POSITION_INT", 3)
            assert msg is not None, "position telemetry stopped under the flood"
            now = time.monotonic()
            gaps.append(now - last_wall)
            last_wall, last = now, msg
        stop.set()
        flooder.join(5)
        sent = sent.value
        simulated_s = (last.time_boot_ms - first.time_boot_ms) / 1000.0
        rate = simulated_s / (last_wall - wall0)
        # Under the flood the vehicle keeps (nearly) real time and its telemetry flowing: before the
        # per-wake-up bound, 0.01-0.11x and gaps of up to 6.8 s.
        print(f"flood: {sent} frames in {last_wall - wall0:.1f} s, simulated time at {rate:.2f}x, "
              f"longest telemetry gap {max(gaps):.2f} s")
        assert sent > 10_000, f"the flood sent only {sent} frames"
        assert rate > 0.5, f"simulated time ran at {rate:.2f}x real time under a flood of {sent} frames"
        assert max(gaps) < 1.0, f"position telemetry (10 Hz) paused {max(gaps):.2f} s"
        assert stack.proc.poll() is None and "Traceback" not in stack.log(), stack.log()
    finally:
        gcs.close()


def test_a_silent_udp_client_is_forgotten_and_the_default_remote_stays():
    """In-process, over real sockets: a UDP link's peer table forgets a client silent for
    UDP_PEER_EXPIRY_S (the link is given the time: waiting 30 s would only slow the suite)."""
    from firmware_sim import links

    link = links.UdpLink("gcs", ("127.0.0.1", 0), ("127.0.0.1", 9), links.Framer(1))
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    try:
        mav = M.MAVLink(None, srcSystem=250, srcComponent=190)
        client.sendto(mav.heartbeat_encode(M.MAV_TYPE_GCS, 0, 0, 0, 0).pack(mav), link.sock.getsockname())
        time.sleep(0.1)
        assert [m.get_type() for _, m in link.receive()] == ["HEARTBEAT"]
        address = client.getsockname()
        assert address in link.peers
        heard = time.monotonic()
        link.expire_peers(heard + links.UDP_PEER_EXPIRY_S / 2)
        assert address in link.peers, "forgotten before its silence was long enough"
        link.expire_peers(heard + links.UDP_PEER_EXPIRY_S + 1)
        assert address not in link.peers and ("127.0.0.1", 9) in link.peers
    finally:
        client.close()
        link.close()
