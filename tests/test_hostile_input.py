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
import os
import socket
import subprocess
import sys
import time

from pymavlink import mavutil

from tests.conftest import ROOT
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
    second = subprocess.run(
        [sys.executable, "-m", "bridge", "up", "--vehicles", "heli", "--speedup", "2", *extra,
         "--instance-offset", str(stack.offset), "--gcs-port", str(stack.gcs_port + 500),
         "--param-dir", str(param_dir), "--duration", "5"],
        cwd=ROOT, capture_output=True, text=True, timeout=60)
    out = second.stdout + second.stderr
    assert second.returncode != 0, out
    assert str(port) in out and "in use" in out, out
    assert "Traceback" not in out, out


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
