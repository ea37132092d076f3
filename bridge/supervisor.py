"""Supervision of a stack's autopilot processes (`bridge up --on-crash restart|stop`).

An autopilot that dies while the stack runs (an exit code, a signal) is said so on the console; its
HEARTBEAT stops by itself, and the world holds the vehicle still and steps on without it. With
`restart` (the default) a new process takes its place: the same ports, parameter file and stored
mission, its plant starting where the vehicle stood (bridge/world.py relink, resume_pose); with
`stop` the whole stack stops with an error. Restarts are bounded (RESTARTS_MAX within
RESTART_WINDOW_S of wall time): past that the vehicle is given up and the others fly on.

A first process that dies before it ran a step is no crash to restart but a start-up failure (a
port in use, a bad option): the stack stops at once, and the process has said why. A restarted one
that dies as early counts as a restart.
"""
import signal
import time
from collections import deque

RESTARTS_MAX = 5
CHECK_EVERY_S = 0.02             # wall time: how soon a dead process is noticed
RESTART_WINDOW_S = 60.0          # wall time: a crash loop is a property of the machine, not of the simulation


def describe_exit(code) -> str:
    """'killed by SIGKILL', 'exited with code 1' (a child's exit code, < 0: the signal)."""
    if code is None:
        return "vanished"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


class Vehicle:
    """One supervised vehicle: its process now, its restarts."""

    def __init__(self, index, name, child):
        self.index = index
        self.name = name                 # 'vehicle 1 (heli, sysid 2)'
        self.child = child
        self.restarts = deque()          # wall times of the restarts within the window
        self.given_up = False

    def restarts_left(self, now) -> int:
        while self.restarts and now - self.restarts[0] > RESTART_WINDOW_S:
            self.restarts.popleft()
        return RESTARTS_MAX - len(self.restarts)


class Supervisor:
    def __init__(self, launcher, start, names, has_run, on_crash="restart", clock_s=lambda: 0.0,
                 say=print, warn=print):
        """start(index, restart: bool) -> a launcher Child; names: one per vehicle; has_run(index):
        its process got past its start-up (answered a step); clock_s: the simulated time to stamp
        messages with; say / warn: console lines (warn: errors)."""
        self.launcher = launcher
        self.start = start
        self.has_run = has_run
        self.names = names
        self.on_crash = on_crash
        self.clock_s = clock_s
        self.say, self.warn = say, warn
        self.vehicles = []
        self.by_pid = {}
        self.failure = None              # why the stack must stop (a sentence), once it must
        self.next_check_at = 0.0

    def start_all(self):
        for index, name in enumerate(self.names):
            vehicle = Vehicle(index, name, self.start(index, False))
            self.vehicles.append(vehicle)
            self.by_pid[vehicle.child.pid] = vehicle

    def children(self):
        """The processes now running (or not yet known to have ended)."""
        return [v.child for v in self.vehicles if v.child is not None]

    def starting_failure(self):
        """At start-up: the first vehicle whose process ended, as a sentence, or None."""
        for pid in self.launcher.take_ended():
            vehicle = self.by_pid.get(pid)
            if vehicle is not None:
                return f"{vehicle.name}: autopilot {describe_exit(vehicle.child.returncode)} before it was up"
        return None

    def check(self) -> bool:
        """Look at the processes that ended; restart, give up or fail. True: the stack must stop
        (self.failure says why). The world asks at every step; the processes are looked at every
        CHECK_EVERY_S of wall time (a system call each: at every step they cost a fast UGV a tenth)."""
        now = time.monotonic()
        if now < self.next_check_at:
            return self.failure is not None
        self.next_check_at = now + CHECK_EVERY_S
        if self.failure is None and self.launcher.server.poll() is not None:
            self.failure = f"the autopilot fork server {describe_exit(self.launcher.server.returncode)}"
        if self.failure is None:
            for pid in self.launcher.take_ended():
                vehicle = self.by_pid.pop(pid, None)
                if vehicle is not None and vehicle.child is not None and vehicle.child.pid == pid:
                    self._ended(vehicle)
                if self.failure is not None:
                    break
        return self.failure is not None

    def _ended(self, vehicle):
        what = f"{vehicle.name}: autopilot {describe_exit(vehicle.child.returncode)} at t={self.clock_s():.2f} s"
        vehicle.child = None
        if not vehicle.restarts and not self.has_run(vehicle.index):
            self.failure = f"{what}, before it was up (see its error above)"
            return
        if self.on_crash == "stop":
            self.failure = f"{what}; stopping the stack (--on-crash stop)"
            return
        now = time.monotonic()
        left = vehicle.restarts_left(now)
        if left <= 0:
            vehicle.given_up = True
            self.warn(f"error: {what}; {RESTARTS_MAX} restarts within {RESTART_WINDOW_S:g} s: giving up on it "
                      "(the others fly on)")
            if all(v.given_up for v in self.vehicles):
                self.failure = "every vehicle has been given up"
            return
        vehicle.restarts.append(now)
        self.say(f"{what}; restarting ({RESTARTS_MAX - left + 1}/{RESTARTS_MAX})")
        try:
            vehicle.child = self.start(vehicle.index, True)
        except (RuntimeError, OSError) as exc:
            self.failure = f"{vehicle.name}: cannot restart its autopilot ({exc})"
            return
        self.by_pid[vehicle.child.pid] = vehicle
