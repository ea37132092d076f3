"""Fixtures that bring up a real stack (`python -m bridge up`) on ports of its own.

Each stack gets an instance offset, so its plant, MAVSDK, GCS and TCP ports differ from any
other stack's (and from the defaults a developer may be using); the GCS UDP port is 15000+K.
"""
import itertools
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_offsets = itertools.count(int(os.environ.get("COOPSITL_TEST_OFFSET", "11")))


@dataclass
class Stack:
    offset: int
    vehicles: list
    proc: subprocess.Popen
    log_path: str
    gcs_port: int

    def sysid(self, i=0):
        return self.offset + i + 1

    def gcs_url(self):
        """pymavlink connection string of the GCS UDP link (we listen, the vehicles send to us)."""
        return f"udpin:127.0.0.1:{self.gcs_port}"

    def mavsdk_url(self, i=0):
        return f"udpin://127.0.0.1:{14540 + self.offset + i}"

    def tcp_url(self, i=0):
        return f"tcp:127.0.0.1:{5760 + 10 * (self.offset + i)}"

    def log(self):
        with open(self.log_path) as f:
            return f.read()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def start_stack(tmp_path, vehicles=("rover",), speedup="4", extra=(), offset=None):
    offset = next(_offsets) if offset is None else offset
    gcs_port = 15000 + offset
    log_path = os.path.join(tmp_path, f"stack-{offset}.log")
    cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", ",".join(vehicles), "--speedup", str(speedup),
           "--instance-offset", str(offset), "--gcs-port", str(gcs_port),
           "--param-dir", os.path.join(tmp_path, "params"), *extra]
    log = open(log_path, "w")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    stack = Stack(offset, list(vehicles), proc, log_path, gcs_port)
    deadline = time.monotonic() + 20
    # Every autopilot has said it is up (its GCS sockets are bound: the world's "connected" comes
    # before that on the internal plant) and the world has them all.
    while not (stack.log().count("] autopilot up:") >= len(vehicles) and "autopilots up in" in stack.log()):
        if proc.poll() is not None or time.monotonic() > deadline:
            stack.stop()
            raise RuntimeError(f"stack did not come up:\n{stack.log()}")
        time.sleep(0.1)
    return stack


def second_stack_on_the_same_ports(stack, param_dir, extra=(), vehicles="rover"):
    """A second `bridge up` on the first stack's instance offset (its own GCS port): it must fail at once,
    without a traceback. Returns what it printed (which should name the port it found taken)."""
    second = subprocess.run(
        [sys.executable, "-m", "bridge", "up", "--vehicles", vehicles, "--speedup", "2", "--duration", "5", *extra,
         "--instance-offset", str(stack.offset), "--gcs-port", str(stack.gcs_port + 500),
         "--param-dir", str(param_dir)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    out = second.stdout + second.stderr
    assert second.returncode != 0, out
    assert "Traceback" not in out, out
    return out


@pytest.fixture
def rover_stack(tmp_path):
    stack = start_stack(tmp_path)
    yield stack
    stack.stop()


@pytest.fixture
def stack_factory(tmp_path):
    stacks = []

    def make(**kwargs):
        stack = start_stack(tmp_path, **kwargs)
        stacks.append(stack)
        return stack
    yield make
    for stack in stacks:
        stack.stop()
