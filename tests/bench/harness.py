"""Runs a world in this process with autopilot processes beside it (forked by the stack's own fork
server, as `bridge up` starts them), headless and in lockstep, on either plant link."""
import atexit
import json
import math
import os
import subprocess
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

    def __init__(self, plan, seed=0, noise="default", offset=40, listen=(), params=None, kind="rover",
                 one_core=True, plant_link="hosted"):
        self.tmp = tempfile.mkdtemp(prefix="bench-")
        if params:
            with open(os.path.join(self.tmp, "p.json"), "w") as f:
                json.dump(params, f)
        self.ports = ports_for(0, offset, 15000 + offset)
        hosted = plant_link == "hosted"
        self.world = World([VehicleSpec(kind, self.ports.plant_tcp, hosted=hosted, sysid=1)], seed=seed,
                           speedup=math.inf, noise=SensorNoise.preset(noise), log=lambda text: None)
        self.samples = []           # (t, north, east, speed, yaw) of the truth, every step
        self.world.observers.append(self._sample)
        argv = ["--vehicle", kind, "--instance", str(self.ports.instance), "--sysid", "1",
                "--gcs-port", str(self.ports.gcs_udp), "--param-file", os.path.join(self.tmp, "p.json"),
                "--mission", plan, "--autostart"]
        if hosted:
            argv += ["--plant", "hosted", "--cosim-fd", "{fd0}", "--world-seed", str(seed), "--noise", noise]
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

    def run(self, duration_s, close=False):
        wall0, cpu0, child0 = time.perf_counter(), time.process_time(), process_cpu_s(self.proc.pid)
        self.world.run(duration_s=duration_s)
        self.wall_s = time.perf_counter() - wall0
        self.world_cpu_s = time.process_time() - cpu0
        self.autopilot_cpu_s = process_cpu_s(self.proc.pid) - child0     # the run only, not its start-up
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


def process_cpu_s(pid):
    """User + system CPU seconds a running process has used (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
