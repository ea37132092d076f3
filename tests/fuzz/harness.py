"""The live rig a fuzz run works against, and the run itself: a helicopter stack (`bridge up`, hosted
plant, real time) whose GCS, MAVSDK and TCP ports take the frames, a world alone serving a plant
port (tests/fuzz/world_alone.py), and the X-Plane decoder in this process. After the frames: every
process alive, no traceback or swallowed error in any log, the vehicle answering, and its parameters
and lists as at the start plus what it acknowledged (writes.py).
"""
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field

from bridge.ports import far_offboard, ports_for
from tests.conftest import ROOT, start_stack
from tests.mavclient import Client

from . import vehicle, writes
from .dialect import GCS_HANDLED, WORLD_HANDLED
from .targets import MavlinkPort, XPlaneDecoder

MAVLINK_PORTS = ("gcs", "offboard", "tcp", "plant")
TARGETS = MAVLINK_PORTS + ("xplane",)
FRAMES_PER_DATAGRAM = 30         # at most; loopback UDP drops whole datagrams only when a buffer is full
GIVE_UP_AFTER_SILENT_SYNCS = 3


@dataclass
class Result:
    target: str
    frames: int = 0
    replies: int = 0
    crashes: int = 0
    tracebacks: int = 0
    wall_s: float = 0.0
    problems: list = field(default_factory=list)

    @property
    def ok(self):
        return not (self.crashes or self.tracebacks or self.problems)


class Rig:
    def __init__(self, work_dir, offset=None, seed=0):
        self.stack = start_stack(str(work_dir), vehicles=("heli",), speedup="1", offset=offset,
                                 extra=("--seed", str(seed)))
        self.offset = self.stack.offset
        self.sysid = self.stack.sysid()
        self.world_port = 4560 + self.offset           # free: the stack's hosted plant has no plant port
        self.world_log_path = os.path.join(str(work_dir), f"world-alone-{self.offset}.log")
        self._world_log = open(self.world_log_path, "w")
        self.world = subprocess.Popen([sys.executable, "-m", "tests.fuzz.world_alone", "--port",
                                       str(self.world_port)], cwd=ROOT, stdout=self._world_log,
                                      stderr=subprocess.STDOUT)
        self.client = None
        self.ports = {}
        self.logs_seen = 0
        try:
            self._meet_the_vehicle()
        except BaseException:
            self.close()
            raise

    def _meet_the_vehicle(self):
        """Wait for both processes; give the vehicle its baseline mission; note what it holds."""
        self.client = Client(self.stack.gcs_url(), source_system=245)
        self.client.wait_heartbeat()
        self._wait_world()
        home = self.client.recv("HOME_POSITION", 20)
        assert home is not None, "no HOME_POSITION"
        result = vehicle.upload_mission(self.client, vehicle.baseline_mission(home.latitude * 1e-7,
                                                                              home.longitude * 1e-7))
        assert result == 0, f"baseline mission refused: {result}"
        self.param_names = [name for name in vehicle.read_params(self.client)]
        self.ledger = writes.Ledger(self.client)

    def _wait_world(self):
        deadline = time.monotonic() + 20
        while "serving" not in self.logs()[1]:
            assert self.world.poll() is None and time.monotonic() < deadline, self.logs()[1]
            time.sleep(0.05)

    def port(self, name):
        """The socket of a target, opened on first use."""
        if name not in self.ports:
            ports = ports_for(0, self.offset, self.stack.gcs_port, far=far_offboard(self.offset))
            opened = {"gcs": lambda: MavlinkPort.udp("gcs", ports.gcs_local),
                      "offboard": lambda: MavlinkPort.udp("offboard", ports.offboard_local),
                      "tcp": lambda: MavlinkPort.tcp("tcp", ports.gcs_tcp),
                      "plant": lambda: MavlinkPort.tcp("plant", self.world_port),
                      "xplane": XPlaneDecoder}[name]()
            self.ports[name] = opened
        return self.ports[name]

    def sync(self, name):
        port = self.port(name)
        if name == "xplane":
            return True
        return port.command_ack() if name == "plant" else port.ping()

    def message_names(self, name):
        """Which messages a target's owner handles (weighted 3 to 1 against the rest of the dialect)."""
        return WORLD_HANDLED if name == "plant" else GCS_HANDLED

    def logs(self):
        with open(self.world_log_path) as f:
            return self.stack.log(), f.read()

    def new_failures(self):
        """Failure lines that appeared in the logs since the last call: (tracebacks, other failures)."""
        lines = [line for text in self.logs() for line in vehicle.failures_in(text)]
        new, self.logs_seen = lines[self.logs_seen:], len(lines)
        return [line for line in new if "Traceback" in line], [line for line in new if "Traceback" not in line]

    def dead(self):
        """[problems]: a process of the rig that exited."""
        out = []
        if self.stack.proc.poll() is not None:
            out.append(f"the stack exited ({self.stack.proc.returncode})")
        if self.world.poll() is not None:
            out.append(f"the plant-port world exited ({self.world.returncode})")
        return out

    def final_checks(self):
        """[problems] at the end of a run: processes, answers, parameters and lists."""
        problems = self.dead()
        if not problems:
            problems += vehicle.answers(self.client)
            problems += self.ledger.differences(self.client)
        return problems

    def close(self):
        for port in self.ports.values():
            port.close()
        if self.client is not None:
            self.client.close()
        self.stack.stop()
        if self.world.poll() is None:
            self.world.terminate()
            try:
                self.world.wait(10)
            except subprocess.TimeoutExpired:
                self.world.kill()
        self._world_log.close()


def datagrams(frames, rng_sizes, stream):
    """Frames grouped as they travel: one write on a stream; on UDP, 1..FRAMES_PER_DATAGRAM a datagram."""
    if stream:
        return [b"".join(frames)]
    out, i = [], 0
    while i < len(frames):
        n = rng_sizes()
        out.append(b"".join(frames[i:i + n]))
        i += n
    return out


def fuzz_target(rig, name, next_frame, frames, batch=200, progress=None, rng_sizes=lambda: 8):
    """Send `frames` frames to a target in batches, each batch synchronised; the Result."""
    result = Result(name)
    port = rig.port(name)
    stream = getattr(port, "stream", False)
    rig.new_failures()
    start = time.monotonic()
    silent = 0
    last_report = start
    while result.frames < frames:
        n = min(batch, frames - result.frames)
        try:
            port.send(datagrams([next_frame() for _ in range(n)], rng_sizes, stream))
            answered = rig.sync(name)
        except (ConnectionError, OSError) as exc:
            result.problems.append(f"after {result.frames} frames: {exc}")
            break
        result.frames += n
        silent = 0 if answered else silent + 1
        if not answered:
            result.problems.append(f"no answer to the sync after {result.frames} frames")
            if silent >= GIVE_UP_AFTER_SILENT_SYNCS or rig.dead():
                break
        now = time.monotonic()
        if progress and now - last_report >= 5.0:
            last_report = now
            progress(f"{name}: {result.frames:,} frames, {result.frames / (now - start):,.0f} frames/s")
    result.wall_s = time.monotonic() - start
    result.replies = port.replies
    if name == "xplane":
        result.crashes += len(port.crashes)
        result.problems += port.crashes[:20]
    tracebacks, failures = rig.new_failures()
    result.tracebacks += len(tracebacks)
    result.crashes += len(failures)
    result.problems += (tracebacks + failures)[:20] + rig.dead()
    return result


def summary_table(results):
    rows = [f"{'target':<10} {'frames':>10} {'replies':>10} {'crashes':>8} {'tracebacks':>10} {'frames/s':>9} "
            f"{'wall s':>7}"]
    for r in results:
        rows.append(f"{r.target:<10} {r.frames:>10,} {r.replies:>10,} {r.crashes:>8} {r.tracebacks:>10} "
                    f"{r.frames / max(r.wall_s, 1e-9):>9,.0f} {r.wall_s:>7.1f}")
    return "\n".join(rows)

