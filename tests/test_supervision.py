"""Supervision of the autopilot processes by `bridge up`, with real processes and sockets:

- a vehicle whose autopilot is killed (SIGKILL) is said so on the console, its HEARTBEAT stops and
  comes back from a new process that holds its parameters and mission and stands where the vehicle
  stood (the world held it still meanwhile), while the other vehicle's HEARTBEAT never stops;
- with --on-crash stop the stack stops instead, with a message and a non-zero exit;
- kill -9 of `bridge up` takes every process of the stack with it: no orphan keeps a port;
- a second stack on the same ports stops at once naming the port, and the first flies on.
"""
import csv
import math
import os
import signal
import socket
import subprocess
import time

from pymavlink import mavutil

from bridge.ports import ports_for
from tests.conftest import second_stack_on_the_same_ports, start_stack
from tests.mavclient import Client, Recorder
from tests.test_pymavlink_rover import REL, WP, download, offset_deg, upload

M = mavutil.mavlink
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED
# North 12 m, then east: the rover is on its way when it is killed.
ROUTE = [(WP, REL, (0, 1, 0, 0), (12, 0, 0)), (WP, REL, (0, 1, 0, 0), (12, 12, 0))]


def _stat(pid):
    """(state, ppid) of a process, or None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return fields[0], int(fields[1])


def _children(pid):
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            stat = _stat(int(entry))
            if stat is not None and stat[1] == pid and stat[0] != "Z":
                found.append(int(entry))
    return found


def _autopilots(stack):
    """{comm name: pid} of the stack's autopilots (the fork server's children), and the server's pid."""
    server = next(p for p in _children(stack.proc.pid) if "firmware_sim.forkserver" in _cmdline(p))
    return {_comm(p): p for p in _children(server)}, server


def _cmdline(pid):
    with open(f"/proc/{pid}/cmdline") as f:
        return f.read().replace("\0", " ")


def _comm(pid):
    with open(f"/proc/{pid}/comm") as f:
        return f.read().strip()


def _gone(pid):
    stat = _stat(pid)
    return stat is None or stat[0] == "Z"          # a zombie holds no port: its parent just has not reaped it


def _wait_for(condition, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def _truth_rows(path, vehicle):
    with open(path) as f:
        return [(float(r["t_s"]), float(r["north_m"]), float(r["east_m"]))
                for r in csv.DictReader(f) if r["vehicle"] == str(vehicle)]


def _north_east_m(msg):
    """GLOBAL_POSITION_INT as metres from home (the rover spawns at home)."""
    lat0, lon0 = offset_deg(0, 0)
    north = (msg.lat * 1e-7 - lat0) * 111_000.0
    east = (msg.lon * 1e-7 - lon0) * 111_000.0 * math.cos(math.radians(lat0))
    return north, east


def test_a_killed_autopilot_comes_back_where_its_vehicle_stood_and_the_other_flies_on(tmp_path):
    truth = os.path.join(str(tmp_path), "truth.csv")
    stack = start_stack(str(tmp_path), vehicles=("rover", "heli"), speedup="4", extra=("--truth-log", truth))
    rover_id, heli_id = stack.sysid(0), stack.sysid(1)
    _wait_for(lambda: f"[heli{heli_id}] autopilot up" in stack.log(), 30, stack.log())   # its TCP port is open
    heli = Recorder(stack.tcp_url(1), sysid=heli_id)         # the helicopter's own link: its HEARTBEATs
    heli.start()
    gcs = Client(stack.gcs_url())
    gcs.target = (rover_id, 1)

    def rover(kind, timeout=5.0, condition=None):
        return gcs.recv(kind, timeout, lambda m: m.get_srcSystem() == rover_id and (condition is None or condition(m)))
    try:
        assert rover("HEARTBEAT", 10) is not None
        gcs.mav.param_set_send(rover_id, 1, b"NAV_ACC_RAD", 1.75, M.MAV_PARAM_TYPE_REAL32)
        assert rover("PARAM_VALUE", 3, lambda m: m.param_id == "NAV_ACC_RAD").param_value == 1.75
        assert upload(gcs, ROUTE) == M.MAV_MISSION_ACCEPTED
        bit = M.MAV_SYS_STATUS_PREARM_CHECK
        assert rover("SYS_STATUS", 30, lambda m: m.onboard_control_sensors_health & bit) is not None
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, 4, 4).result == M.MAV_RESULT_ACCEPTED
        on_its_way = rover("GLOBAL_POSITION_INT", 30, lambda m: _north_east_m(m)[0] > 5.0)
        assert on_its_way is not None, "the rover did not drive its mission"

        pids, _ = _autopilots(stack)
        heli_pid = pids[f"autopilot-heli{heli_id}"[:15]]
        rover_pid = next(pid for name, pid in pids.items() if name.startswith("autopilot-rover"))
        os.kill(rover_pid, signal.SIGKILL)
        killed_at = time.monotonic()
        mark = heli.mark()
        last_seen = _north_east_m(on_its_way)
        gcs.drain()
        line = f"vehicle 0 (rover, sysid {rover_id}): autopilot killed by SIGKILL"
        _wait_for(lambda: line in stack.log(), 10, f"no console line {line!r}:\n{stack.log()}")
        assert "restarting (1/5)" in stack.log(), stack.log()

        # Back from a new process: disarmed, as PX4 reboots, with what it held, where it stood.
        back = rover("HEARTBEAT", 15, lambda m: not m.base_mode & ARMED)
        assert back is not None, "no HEARTBEAT from the restarted rover"
        new_pid = next(pid for name, pid in _autopilots(stack)[0].items() if name.startswith("autopilot-rover"))
        assert new_pid != rover_pid and _gone(rover_pid)
        gcs.mav.param_request_read_send(rover_id, 1, b"NAV_ACC_RAD", -1)
        assert rover("PARAM_VALUE", 3, lambda m: m.param_id == "NAV_ACC_RAD").param_value == 1.75
        items = download(gcs)
        assert [(i.x, i.y) for i in items] == [tuple(int(v * 1e7) for v in offset_deg(n, e))
                                               for _, _, _, (n, e, _) in ROUTE]
        here = rover("GLOBAL_POSITION_INT", 20, lambda m: m.lat != 0)
        assert here is not None
        north, east = _north_east_m(here)
        assert math.hypot(north - last_seen[0], east - last_seen[1]) < 3.0, \
            f"restarted at {north:.1f}, {east:.1f} m, last seen at {last_seen[0]:.1f}, {last_seen[1]:.1f} m"
        assert north > 4.0, "the restarted rover reports its spawn point, not where it stood"

        # The helicopter's HEARTBEAT went on throughout, from the same process.
        _wait_for(lambda: len(heli.since(mark, "HEARTBEAT")) >= 3, 10, "the helicopter's HEARTBEAT stopped")
        assert not _gone(heli_pid)
        assert time.monotonic() - killed_at < 30
        assert "Traceback" not in stack.log(), stack.log()
    finally:
        heli.close()
        gcs.close()
        stack.stop()
    _heli_heartbeat_gaps_ok(heli)
    # The world's ground truth: the rover never jumped (held still, then resumed from there).
    rows = _truth_rows(truth, 0)
    steps = [math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in zip(rows, rows[1:])]
    assert max(steps) < 0.3, f"the rover's truth jumped {max(steps):.2f} m between two samples"


def _heli_heartbeat_gaps_ok(heli):
    """The longest wall time between two of the helicopter's HEARTBEATs (1 Hz of wall time at least)
    stays short: the world never waited for the dead rover (it would have waited 5 s)."""
    times = [m._timestamp for m in heli.since(0, "HEARTBEAT")]
    assert len(times) >= 5
    gap = max(b - a for a, b in zip(times, times[1:]))
    assert gap < 3.0, f"the helicopter's HEARTBEAT stopped for {gap:.1f} s"


def test_b_on_crash_stop_stops_the_stack_with_a_message(tmp_path):
    stack = start_stack(str(tmp_path), vehicles=("rover",), speedup="2", extra=("--on-crash", "stop"))
    try:
        [pid] = _autopilots(stack)[0].values()
        os.kill(pid, signal.SIGKILL)
        code = stack.proc.wait(timeout=20)
    finally:
        stack.stop()
    log = stack.log()
    assert code != 0, log
    assert f"vehicle 0 (rover, sysid {stack.sysid()}): autopilot killed by SIGKILL" in log, log
    assert "stopping the stack (--on-crash stop)" in log and "restarting" not in log, log


def test_c_kill_9_of_bridge_up_leaves_no_orphan_and_frees_the_ports(tmp_path):
    stack = start_stack(str(tmp_path), vehicles=("rover", "heli"), speedup="2")
    try:
        autopilots, server = _autopilots(stack)
        pids = [server, *autopilots.values()]
        assert len(pids) == 3
        os.kill(stack.proc.pid, signal.SIGKILL)
        stack.proc.wait(timeout=5)
        _wait_for(lambda: all(_gone(p) for p in pids), 5,
                  f"still running after kill -9 of bridge up: {[p for p in pids if not _gone(p)]}")
    finally:
        stack.stop()
    for i in range(2):
        ports = ports_for(i, stack.offset, stack.gcs_port)
        for port in (ports.gcs_local, ports.offboard_local):          # the GCS and MAVSDK links' own ports
            _bindable(socket.SOCK_DGRAM, port)
        _bindable(socket.SOCK_STREAM, ports.gcs_tcp)


def _bindable(kind, port):
    """Bind the port as the autopilot does (TCP with SO_REUSEADDR); on failure, who holds it."""
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            holders = subprocess.run(["ss", "-anp"], capture_output=True, text=True).stdout
            raise AssertionError(f"port {port} still taken: " +
                                 "; ".join(line for line in holders.splitlines() if f":{port} " in line)) from None


def test_d_a_port_clash_fails_fast_naming_the_port_and_the_first_stack_flies_on(tmp_path):
    stack = start_stack(str(tmp_path), vehicles=("rover",), speedup="2")
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        out = second_stack_on_the_same_ports(stack, tmp_path / "params2")
        assert f"{18570 + stack.offset}" in out and "in use" in out, out
        assert "restarting" not in out and "Traceback" not in out, out      # a start-up failure is no crash
        gcs.drain()
        assert gcs.recv("HEARTBEAT", 3) is not None
        assert stack.proc.poll() is None
        assert "restarting" not in stack.log() and "Traceback" not in stack.log(), stack.log()
    finally:
        gcs.close()
        stack.stop()


def _upload_killed_after(gcs, items, sent_before_kill, pid):
    """A mission upload during which the autopilot is SIGKILLed once `sent_before_kill` items went out
    (all of them: once their MISSION_ACK came). True if the upload was acknowledged."""
    ts, tc = gcs.target
    gcs.drain()
    gcs.mav.mission_count_send(ts, tc, len(items), 0)
    sent = 0
    while True:
        if sent == sent_before_kill < len(items):
            os.kill(pid, signal.SIGKILL)
            return False
        msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 3)
        assert msg is not None, "the vehicle stopped answering the upload"
        if msg.get_type() == "MISSION_ACK":
            assert msg.type == M.MAV_MISSION_ACCEPTED, msg
            os.kill(pid, signal.SIGKILL)
            return True
        command, frame, params, (x, y, z) = items[msg.seq]
        gcs.mav.mission_item_int_send(ts, tc, msg.seq, frame, command, int(msg.seq == 0), 1, *params, x, y, z, 0)
        sent = max(sent, msg.seq + 1)


def test_e_sigkill_in_the_middle_of_uploads_keeps_exactly_the_last_acknowledged_mission(tmp_path):
    """PX4's dataman: a restarted vehicle holds the mission it acknowledged last, never a partial one.
    Five kills (the restart budget of a minute), each at a seeded random moment of an upload."""
    import random

    from tests.lossy_link import mission

    rng = random.Random(17)
    stack = start_stack(tmp_path, vehicles=("rover",), speedup="1")
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        acknowledged = []
        for trial in range(5):
            items = mission(12, seed=trial)
            pid = next(iter(_autopilots(stack)[0].values()))
            sent_before_kill = len(items) if trial == 2 else rng.randrange(len(items))
            if _upload_killed_after(gcs, items, sent_before_kill, pid):
                acknowledged = items
            _wait_for(lambda: _gone(pid), 5, "the autopilot outlived its SIGKILL")
            _wait_for(lambda: set(_autopilots(stack)[0].values()) - {pid}, 20, f"no restart:\n{stack.log()}")
            _wait_for(lambda: gcs.recv("HEARTBEAT", 0.5) is not None, 20, "the restarted vehicle is silent")
            stored = [(m.command, m.x, m.y) for m in download(gcs)]
            assert stored == [(c, x, y) for c, _, _, (x, y, _) in acknowledged], \
                f"trial {trial}: killed after {sent_before_kill} items, the stored mission is not the last acknowledged"
        assert stack.log().count("restarting (") == 5
    finally:
        gcs.close()
        stack.stop()
