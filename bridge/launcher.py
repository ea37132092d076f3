"""Autopilot processes for `bridge up`, started by one fork server (python -m firmware_sim.forkserver)
that has imported everything once: milliseconds a vehicle instead of an interpreter's start-up, and
shared pages instead of a copy of every module per vehicle. bridge knows the server only by its
command line and its control protocol (documented there); it never imports firmware_sim.

The server and every autopilot die with this process, kill -9 included: the server by its death
signal, the autopilots at the EOF of a pipe whose only write end this process holds (the lifeline).
"""
import json
import os
import signal
import socket
import subprocess
import sys
import time

REPLY_TIMEOUT_S = 60.0
EXITS_EVERY_S = 0.02            # exit reports are looked for this often (wall time) at most


class Launcher:
    def __init__(self, cwd=None, stdout=None):
        """stdout: where the autopilots print (default: this process's stdout)."""
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        lifeline_r, self.lifeline = os.pipe()          # both ends close-on-exec: only lifeline_r is passed on
        self.server = subprocess.Popen([sys.executable, "-m", "firmware_sim.forkserver",
                                        "--control-fd", str(theirs.fileno()), "--lifeline-fd", str(lifeline_r)],
                                       pass_fds=[theirs.fileno(), lifeline_r], cwd=cwd, stdout=stdout)
        theirs.close()
        os.close(lifeline_r)
        self.control = ours
        self.exits = {}                 # pid -> exit code of the children that ended
        self.ended = []                 # pids whose exit was filed and not yet taken by take_ended()
        self.collected_at = -1.0

    def start(self, argv, fds=()):
        """A vehicle's autopilot, as `python -m firmware_sim ARGV`; fds are handed down ("{fd0}", ...)."""
        socket.send_fds(self.control, [json.dumps({"argv": list(argv)}).encode()], list(fds))
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while True:
            reply = self._read(max(0.0, deadline - time.monotonic()))
            if reply is None:
                raise RuntimeError("the autopilot fork server did not answer "
                                   f"(exit code {self.server.poll()})")
            if "pid" in reply:
                return Child(self, reply["pid"])

    def _read(self, timeout_s):
        """One reply (exit reports are filed on the way), or None on a timeout or a dead server."""
        self.control.settimeout(timeout_s)
        try:
            data = self.control.recv(4096)
        except (socket.timeout, BlockingIOError):
            return None
        if not data:
            return None
        reply = json.loads(data)
        if "exit" in reply:
            self.exits[reply["exit"]] = reply["code"]
            self.ended.append(reply["exit"])
        return reply

    def take_ended(self):
        """The pids that ended since the last call (exit codes in self.exits), without blocking."""
        self.collect_exits()
        ended, self.ended = self.ended, []
        return ended

    def collect_exits(self):
        """File the exit reports waiting, without blocking; at most every EXITS_EVERY_S (the world
        asks for every child at every step)."""
        now = time.monotonic()
        if now - self.collected_at < EXITS_EVERY_S:
            return
        self.collected_at = now
        while self._read(0.0) is not None:
            pass

    def close(self):
        self.control.close()               # the server stops its children and exits
        try:
            self.server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.server.kill()
            self.server.wait()
        if self.lifeline >= 0:
            os.close(self.lifeline)        # any autopilot still there goes now
            self.lifeline = -1


class Child:
    """A forked autopilot, with the subprocess.Popen methods bridge up uses."""

    def __init__(self, launcher, pid):
        self.launcher = launcher
        self.pid = pid

    @property
    def returncode(self):
        return self.launcher.exits.get(self.pid)

    def poll(self):
        if self.pid not in self.launcher.exits:
            self.launcher.collect_exits()
        return self.returncode

    def wait(self, timeout=None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"autopilot {self.pid}", timeout)
            self.launcher._read(0.05)
        return self.returncode

    def send_signal(self, sig):
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self):
        self.send_signal(signal.SIGTERM)

    def kill(self):
        self.send_signal(signal.SIGKILL)
