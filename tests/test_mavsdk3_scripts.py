"""User scripts written for MAVSDK-Python 3.x (the gRPC package and its bundled mavsdk_server), run as they
would be run by a user: `python SCRIPT.py SYSTEM_ADDRESS`, with the python of the 3.x venv that `make test`
builds (.venv-mavsdk3; the 4.x binding in .venv has the same package name, so it cannot live there).

The scripts are tests/mavsdk3/*.py: each flies one behaviour against a helicopter stack homed at the MAVSDK
examples' Zurich coordinates and exits 0 only if telemetry showed it happened. Here each one runs as a
subprocess in its own session, on a gRPC port of its own (`--grpc-port`), and must exit 0 and leave no
mavsdk_server behind. To keep the file fast, the scripts share two stacks (8x and 16x, see LANES) that run side by
side, one lane of scripts each; a lane starts a fresh stack when a script left the vehicle armed or in the
air, the stack died, or the battery ran low. A failing script's output, the vehicle's STATUSTEXTs during it
and the stack's log tail are in the assertion message.
"""
import dataclasses
import os
import signal
import socket
import subprocess
import threading
import time
from concurrent.futures import Future

import pytest
from pymavlink import mavutil

from tests.conftest import ROOT, start_stack
from tests.mavclient import Recorder

M = mavutil.mavlink
ZURICH = "47.397742,8.545594,488"        # the MAVSDK examples' home (PX4 SITL's default)
SCRIPTS_DIR = os.path.join(ROOT, "tests", "mavsdk3")
VENV3_PYTHON = os.environ.get("MAVSDK3_PYTHON") or os.path.join(ROOT, ".venv-mavsdk3", "bin", "python")
MIN_BATTERY_PERCENT = 35                 # below this a lane starts a fresh stack before its next script

# Script -> its wall-time limit (its --timeout) at its lane's speed-up; each passes in well under a third of it.
LIMIT_S = {
    "takeoff_and_land": 40, "orbit": 45, "mission": 45, "follow_me": 45, "log_files": 30, "ftp": 30,
    "calibration": 40, "goto": 45, "offboard_velocity_body": 50, "offboard_attitude": 45,
}
# Two lanes, each on a helicopter stack of its own, run in parallel; the scripts of a lane run in order
# (log_files after flights, so there are logs; calibration first, on a vehicle that has not flown). The
# offboard scripts hold each setpoint for a wall-clock time, as a user's script does: they run at 8x, where
# that is a few simulated seconds; the others are simulated-time bound and run at 16x.
LANES = [
    ("heli", "16", ["takeoff_and_land", "orbit", "mission", "follow_me", "log_files", "ftp"]),
    ("heli", "8", ["calibration", "goto", "offboard_velocity_body", "offboard_attitude"]),
]
SCRIPTS = [name for _, _, names in LANES for name in names]
assert set(SCRIPTS) == set(LIMIT_S)


def require_venv():
    if not os.access(VENV3_PYTHON, os.X_OK):
        pytest.fail(f"the MAVSDK-Python 3.x venv is missing: {VENV3_PYTHON} does not exist. Run `make test` "
                    f"(it builds .venv-mavsdk3 first), or `make mavsdk3` to build only that venv.", pytrace=False)


def script_env():
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


_ports_lock, _ports_given = threading.Lock(), set()


def distinct_free_port():
    """A free TCP port not handed to another script of this run (mavsdk_server's gRPC port)."""
    with _ports_lock:
        while True:
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            if port not in _ports_given and port != 50051:
                _ports_given.add(port)
                return port


def group_alive(pgid):
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


@dataclasses.dataclass
class Run:
    name: str
    rc: object                    # the exit status, or "timeout"
    output: str
    wall_s: float
    offset: int
    grpc_port: int
    leftover: bool                # a process of the script's session (its mavsdk_server) outlived it
    statustexts: list
    stack_log: str
    notes: list

    def report(self):
        texts = "\n".join(f"    {t}" for t in self.statustexts[-25:]) or "    (none)"
        notes = "".join(f"\n{n}" for n in self.notes)
        return (f"{self.name}.py exited {self.rc} after {self.wall_s:.1f} s (stack offset {self.offset}, "
                f"gRPC port {self.grpc_port}){notes}\n--- script output ---\n{self.output}"
                f"--- vehicle STATUSTEXTs during the script ---\n{texts}\n"
                f"--- stack log (tail) ---\n{self.stack_log}")


class VehicleWatch(Recorder):
    """What the lane needs from the GCS link: arming, landed state, battery, and the vehicle's STATUSTEXTs."""
    TYPES = ["HEARTBEAT", "EXTENDED_SYS_STATE", "SYS_STATUS", "STATUSTEXT"]


class Lane(threading.Thread):
    def __init__(self, tmp_dir, vehicles, speedup, names, futures):
        super().__init__(daemon=True, name=f"mavsdk3-lane-{names[0]}")
        self.tmp_dir, self.vehicles, self.speedup, self.names, self.futures = tmp_dir, vehicles, speedup, names, futures
        self.stack = self.watch = None

    def run(self):
        try:
            for name in self.names:
                future = self.futures[name]
                try:
                    notes = self._ensure_stack()
                    future.set_result(self._run_script(name, notes))
                except BaseException as exc:        # noqa: BLE001  (the test of that script reports it)
                    future.set_exception(exc)
        finally:
            self._stop_stack()

    # --- the stack ------------------------------------------------------------------------------------
    def _start_stack(self):
        self.stack = start_stack(self.tmp_dir, vehicles=self.vehicles, speedup=self.speedup, extra=("--home", ZURICH))
        self.watch = VehicleWatch(self.stack.gcs_url(), sysid=self.stack.sysid())
        self.watch.start()
        self.watch.wait("HEARTBEAT", timeout=10.0, since=0)

    def _stop_stack(self):
        if self.watch is not None:
            self.watch.close()
        if self.stack is not None:
            self.stack.stop()
        self.stack = self.watch = None

    def _unfit(self):
        """Why the stack cannot serve the next script (None: it can)."""
        if self.stack.proc.poll() is not None:
            return f"the stack exited ({self.stack.proc.returncode})"
        try:
            hb = self.watch.wait("HEARTBEAT", timeout=3.0)
            ext = self.watch.wait("EXTENDED_SYS_STATE", timeout=3.0)
            status = self.watch.wait("SYS_STATUS", timeout=3.0)
        except AssertionError as exc:
            return f"the vehicle went quiet: {exc}"
        if hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
            return "the vehicle was left armed"
        if ext.landed_state != M.MAV_LANDED_STATE_ON_GROUND:
            return f"the vehicle was left off the ground (landed_state {ext.landed_state})"
        if 0 <= status.battery_remaining < MIN_BATTERY_PERCENT:
            return f"the battery is at {status.battery_remaining} %"
        return None

    def _ensure_stack(self):
        if self.stack is None:
            self._start_stack()
            return []
        reason = self._unfit()
        if reason is None:
            return []
        offset = self.stack.offset
        self._stop_stack()
        self._start_stack()
        return [f"(a fresh stack, offset {self.stack.offset}: on the previous one, offset {offset}, {reason})"]

    # --- one script -------------------------------------------------------------------------------------
    def _run_script(self, name, notes):
        port = distinct_free_port()
        limit = LIMIT_S[name]
        cmd = [VENV3_PYTHON, os.path.join(SCRIPTS_DIR, f"{name}.py"), self.stack.mavsdk_url(),
               "--grpc-port", str(port), "--timeout", str(limit)]
        mark = self.watch.mark()
        started = time.monotonic()
        proc = subprocess.Popen(cmd, cwd=self.tmp_dir, env=script_env(), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        try:
            # The script's own limit, plus its clean-up after a failure (landing: up to 45 s) and start-up.
            output, _ = proc.communicate(timeout=limit + 60)
            rc = proc.returncode
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            output, _ = proc.communicate()
            rc = "timeout"
            notes = notes + [f"(the script did not end within {limit + 60} s and was killed)"]
        wall = time.monotonic() - started
        # The script's session holds the script and the mavsdk_server it started, nothing else.
        leftover = False
        deadline = time.monotonic() + 3.0
        while group_alive(proc.pid):
            if time.monotonic() > deadline:
                leftover = True
                os.killpg(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.05)
        texts = [m.text for m in self.watch.since(mark, "STATUSTEXT")]
        return Run(name, rc, output, wall, self.stack.offset, port, leftover, texts, self.stack.log()[-2500:], notes)


@pytest.fixture(scope="module")
def lanes(request, tmp_path_factory):
    """script name -> Future of its Run; the lanes start at the first test and run while the tests wait. Only
    the scripts whose tests were selected run (`-k follow_me` runs one)."""
    if not os.access(VENV3_PYTHON, os.X_OK):
        yield None                      # every test fails in require_venv()
        return
    selected = {item.callspec.params["name"] for item in request.session.items
                if item.module is request.module and getattr(item, "originalname", "") == "test_mavsdk3_script"}
    futures = {name: Future() for name in SCRIPTS if name in selected}
    threads = [Lane(str(tmp_path_factory.mktemp(f"mavsdk3-lane{i}")), (vehicles,), speedup,
                    [n for n in names if n in selected], futures)
               for i, (vehicles, speedup, names) in enumerate(LANES) if any(n in selected for n in names)]
    for t in threads:
        t.start()
    yield futures
    for t in threads:
        t.join(timeout=120)


def test_mavsdk3_venv_has_mavsdk_3_and_its_server():
    require_venv()
    probe = ("import importlib.metadata as m, os, subprocess, warnings; warnings.simplefilter('ignore'); "
             "import mavsdk; print(m.version('mavsdk')); "
             "b = os.path.join(os.path.dirname(mavsdk.__file__), 'bin', 'mavsdk_server'); "
             "print(subprocess.run([b, '--help'], capture_output=True, text=True, timeout=20).stdout.splitlines()[0])")
    out = subprocess.run([VENV3_PYTHON, "-c", probe], capture_output=True, text=True, timeout=60, env=script_env())
    assert out.returncode == 0, f"the 3.x venv cannot import mavsdk or run mavsdk_server:\n{out.stdout}{out.stderr}"
    version, usage = out.stdout.splitlines()[:2]
    assert version.startswith("3."), f"{VENV3_PYTHON} has mavsdk {version}, not 3.x: rebuild it with `make clean test`"
    assert "mavsdk_server" in usage, f"the bundled mavsdk_server printed {usage!r}"


@pytest.mark.timeout(400)
@pytest.mark.parametrize("name", SCRIPTS)
def test_mavsdk3_script(lanes, name):
    require_venv()
    run = lanes[name].result(timeout=380)
    print(run.report())
    assert run.rc == 0, run.report()
    assert not run.leftover, f"{name}.py ended but left its mavsdk_server running\n{run.report()}"
