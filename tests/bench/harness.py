"""Runs a world in this process with autopilot processes beside it (forked by the stack's own fork
server, as `bridge up` starts them), headless and in lockstep, on either plant link."""
import atexit
import cProfile
import io
import json
import math
import os
import pstats
import subprocess
import sys
import tempfile
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from bridge import cores  # noqa: E402
from bridge.cosim import yaw_of  # noqa: E402
from bridge.launcher import Launcher  # noqa: E402
from bridge.ports import ports_for  # noqa: E402
from bridge.sensors import SensorNoise  # noqa: E402
from bridge.world import VehicleSpec, World  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class Run:
    """One headless run: world + one autopilot (rover or heli) with a preloaded, auto-started mission;
    plant_link "hosted" (the plant in the autopilot's process) or "mavlink" (the PX4 simulator link)."""

    def __init__(self, plan, seed=0, noise="default", offset=40, profile=False, listen=(), params=None, kind="rover",
                 one_core=True, sample_every_steps=1, plant_link="hosted"):
        self.tmp = tempfile.mkdtemp(prefix="bench-")
        if params:
            with open(os.path.join(self.tmp, "p.json"), "w") as f:
                json.dump(params, f)
        self.ports = ports_for(0, offset, 15000 + offset)
        hosted = plant_link == "hosted"
        self.world = World([VehicleSpec(kind, self.ports.plant_tcp, hosted=hosted, sysid=1)], seed=seed,
                           speedup=math.inf, noise=SensorNoise.preset(noise), log=lambda text: None)
        self.samples = []           # (t, north, east, speed, yaw) of the truth, every sample_every_steps
        self.sample_every_steps = sample_every_steps     # a speed run samples sparsely: it measures the stack
        self.world.observers.append(self._sample)
        self.fw_profile = os.path.join(self.tmp, "fw.prof") if profile else None
        argv = ["--vehicle", kind, "--instance", str(self.ports.instance), "--sysid", "1",
                "--gcs-port", str(self.ports.gcs_udp), "--param-file", os.path.join(self.tmp, "p.json"),
                "--mission", plan, "--autostart"]
        if hosted:
            argv += ["--plant", "hosted", "--cosim-fd", "{fd0}", "--world-seed", str(seed), "--noise", noise]
        if self.fw_profile:
            argv += ["--profile", self.fw_profile]
        self.listen = set(listen)
        self.messages = []
        self.gcs = None
        if self.listen:
            self.gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.ports.gcs_udp}", source_system=250)
        self.launcher = Launcher(cwd=ROOT, stdout=subprocess.DEVNULL)
        end = self.world.vehicle_ends.pop(0, None)
        self.proc = self.launcher.start(argv, [end.fileno()] if end else [])
        if end:
            end.close()
        atexit.register(self._kill)       # a bench that fails half-way leaves no autopilot behind
        self.saved_affinity, self.core = pin_like_bridge_up(self.proc.pid, one_core)
        self.world.wait_for_autopilots(20)
        self.listener = None
        if self.gcs:
            self.gcs.wait_heartbeat(timeout=10)
            for msg_id, hz in self.listen:
                self.gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                               1e6 / hz, 0, 0, 0, 0, 0)
            self.stop_listening = threading.Event()
            self.listener = threading.Thread(target=self._listen, daemon=True)
            self.listener.start()

    def _sample(self, world):
        if world.step_count % self.sample_every_steps:
            return
        slot = world.slots[0]
        t = slot.truth
        if slot.spec.kind == "rover":
            yaw = yaw_of(t.quat_wxyz)
            speed = t.vel_ned_m_s[0] * math.cos(yaw) + t.vel_ned_m_s[1] * math.sin(yaw)
            self.samples.append((world.time_s, t.pos_ned_m[0], t.pos_ned_m[1], speed, yaw))
        else:
            self.samples.append((world.time_s, *t.pos_ned_m))

    def _listen(self):
        while not self.stop_listening.is_set():
            msg = self.gcs.recv_match(blocking=True, timeout=0.2)
            if msg is not None and msg.get_srcSystem() == 1:
                self.messages.append(msg)

    def run(self, duration_s, profile=False, close=False):
        profiler = cProfile.Profile() if profile else None
        wall0, cpu0, child0 = time.perf_counter(), time.process_time(), process_cpu_s(self.proc.pid)
        steal0 = steal_s(self.core)
        if profiler:
            profiler.enable()
        self.world.run(duration_s=duration_s)
        if profiler:
            profiler.disable()
        self.wall_s = time.perf_counter() - wall0
        self.world_cpu_s = time.process_time() - cpu0
        self.autopilot_cpu_s = process_cpu_s(self.proc.pid) - child0     # the run only, not its start-up
        self.steal_s = steal_s(self.core) - steal0
        self.world_profile = profiler
        if close:
            self.close()
        return self

    def close(self):
        if self.listener:
            self.stop_listening.set()
            self.listener.join()
        self.proc.terminate()
        self.proc.wait()
        self.launcher.close()
        self.world.close()
        os.sched_setaffinity(0, self.saved_affinity)
        if self.gcs:
            self.gcs.close()


    def _kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.launcher.close()


def pin_like_bridge_up(autopilot_pid, one_core=True):
    """As `bridge up --speedup max` places them: this process (the world) and the autopilot take
    turns on one core. Returns (this process's previous affinity, the core or None)."""
    saved = cores.available()
    core = cores.choose("auto" if one_core else "all", fast_lockstep=True)
    cores.pin(autopilot_pid, core)
    cores.pin(0, core)
    return saved, core


def median_of_three(make_run, sim_s):
    """(the median run by wall time, all three): the machine is noisy."""
    runs = [make_run().run(sim_s, close=True) for _ in range(3)]
    return sorted(runs, key=lambda r: r.wall_s)[1], runs


def process_cpu_s(pid):
    """User + system CPU seconds a running process has used (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def steal_s(core):
    """Seconds the hypervisor has taken from a core ('steal' in /proc/stat; all cores for None):
    time the stack wanted the core and the virtual machine did not have it."""
    name = "cpu" if core is None else f"cpu{core}"
    with open("/proc/stat") as f:
        for line in f:
            fields = line.split()
            if fields[0] == name:
                return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    return 0.0


def top_functions(stats_source, n=8):
    out = io.StringIO()
    stats = pstats.Stats(stats_source, stream=out)
    stats.sort_stats("tottime").print_stats(n)
    lines = [ln for ln in out.getvalue().splitlines() if ln.strip() and (ln.strip()[0].isdigit())]
    return lines[:n]


_ECHO_PEER = r"""
import select, socket, sys
sock = socket.create_connection(("127.0.0.1", int(sys.argv[1])))
sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
sock.setblocking(False)
poller = select.poll()
poller.register(sock.fileno(), select.POLLIN)
reply = bytes(int(sys.argv[2]))
while True:
    poller.poll(5000)
    if not sock.recv(65536):
        break
    sock.sendall(reply)
"""


def plant_link_floor_us(exchanges=8000, ask_bytes=68, reply_bytes=80):
    """Wall microseconds of one bare lockstep exchange: a frame out, a frame back, over loopback TCP
    between two Python processes on one core, as the world and an autopilot do with HIL_SENSOR and
    HIL_ACTUATOR_CONTROLS but with no work between. The stack's cycle cannot be cheaper."""
    import select
    import socket
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    peer = subprocess.Popen([sys.executable, "-c", _ECHO_PEER, str(port), str(reply_bytes)])
    saved, _ = pin_like_bridge_up(peer.pid)
    try:
        conn, _ = server.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        poller = select.poll()                  # as both ends of the plant link wait
        poller.register(conn.fileno(), select.POLLIN)
        ask = bytes(ask_bytes)
        started = time.perf_counter()
        for _ in range(exchanges):
            conn.sendall(ask)
            poller.poll(5000)
            conn.recv(65536)
        floor_us = (time.perf_counter() - started) / exchanges * 1e6
        conn.close()
        peer.wait(10)
    finally:
        if peer.poll() is None:
            peer.kill()
        server.close()
        os.sched_setaffinity(0, saved)
    return floor_us


def in_process_cycle_us(plan, kind, sim_s, offset=44):
    """Wall microseconds per world step with the world and a real autopilot in this one process and
    thread, each HIL_SENSOR answered before the world waits for the reply: the stack's own work, the
    same sockets and syscalls, and no hand-over between processes. (stack cycle - this) is what the
    two processes' turns on one core cost."""
    from firmware_sim.autopilot import Autopilot
    from missions.formats import read_any
    ports = ports_for(0, offset, 15000 + offset)
    tmp = tempfile.mkdtemp(prefix="bench-inproc-")
    world = World([VehicleSpec(kind, ports.plant_tcp)], speedup=math.inf, log=lambda text: None)
    ap = Autopilot(kind, ports.sysid, ("127.0.0.1", ports.plant_tcp), ("127.0.0.1", ports.gcs_udp),
                   ("127.0.0.1", ports.gcs_local), ("127.0.0.1", ports.offboard_udp),
                   ("127.0.0.1", ports.offboard_local), ("127.0.0.1", ports.gcs_tcp),
                   param_file=os.path.join(tmp, "p.json"), log=lambda text: None)
    try:
        ap.load_plan(read_any(plan))
        ap.autostart = True
        ap.plant.try_connect(time.monotonic())
        world.wait_for_autopilots(10)
        world_wait = world._await_replies

        def autopilot_then_wait():          # the autopilot's turn, then the world's (non-blocking) wait
            ap.handle_plant()
            world_wait()
        world._await_replies = autopilot_then_wait
        started = time.perf_counter()
        world.run(duration_s=sim_s)
        return (time.perf_counter() - started) / world.step_count * 1e6
    finally:
        ap.close()
        world.close()
