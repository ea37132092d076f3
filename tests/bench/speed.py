"""Speed and scale (the figures of the speed-and-scale issue), each beside its target, ArduPilot SITL's
figure on this machine as a fixed reference line, and the previous design (`--plant-link mavlink`:
the world steps the plant and hands the autopilot a MAVLink message every cycle) measured in this
same run. Every figure is a whole `python -m bridge up` as a user runs it, measured from outside:

  real-time factor  one vehicle flying a mission (all the run) at --speedup max, on one core (bridge up's choice),
                    median of three, hosted and previous design interleaved A B A B A B
  CPU per vehicle   four vehicles on missions at --speedup 1: the CPU of every process of the stack
                    (world, fork server, autopilots) over a 20 s window, per vehicle, % of one core
  held at real time N vehicles at --speedup 1 for 60 s: simulated/wall time >= 0.98 (within 2 %)
  memory, start-up  of the 100-helicopter stack: RSS and USS (pages of its own) per autopilot, PSS
                    of the whole stack, and the time until all 100 autopilots were up
"""
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

from bridge.bringup import DEFAULT_HOME, spawn_points
from geodesy import LocalFrame
from missions.formats import Plan, PlanItem, write_plan

NAME = "speed"
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TICK = os.sysconf("SC_CLK_TCK")
# ArduPilot SITL built from source on this machine, interleaved with the previous design (the issue).
ARDUPILOT = {"heli_rtf": "26-41x (median ~30x)", "rover_rtf": "64-105x (median ~64x)",
             "heli_cpu": "7.7-8.8 %", "rover_cpu": "4.5-5.8 %", "held": "~25 helicopters by its CPU",
             "memory": "7.8 MB RSS per vehicle"}
NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND = 16, 22, 21


def verdict(ok):
    return "ok" if ok else "MISSED"


# --- missions -------------------------------------------------------------------------------------
def mission_files(tmp, kinds, laps=1):
    """One plan per vehicle from its spawn point: a helicopter takes off to 8 m, flies a 25 m square
    at 5 m/s `laps` times and lands; a rover drives the square at 3 m/s `laps` times. (A lap takes
    the helicopter about 25 s and the rover about 35 s: the speed figures fly for the whole run.)"""
    frame = LocalFrame(*DEFAULT_HOME)
    paths = []
    for i, (kind, spawn) in enumerate(zip(kinds, spawn_points(kinds))):
        def at(dn, de, alt):
            lat, lon, _ = frame.to_geodetic(spawn[0] + dn, spawn[1] + de, 0.0)
            return [0, 0, 0, math.nan, lat, lon, alt]
        square = [(25.0, 0.0), (25.0, 25.0), (0.0, 25.0), (0.0, 0.0)] * laps
        if kind == "heli":
            items = [PlanItem(NAV_TAKEOFF, 3, at(0, 0, 8.0))] + [PlanItem(NAV_WAYPOINT, 3, at(n, e, 8.0))
                                                                for n, e in square] + [PlanItem(NAV_LAND, 3, at(0, 0, 0))]
            plan = Plan(items=items, home=DEFAULT_HOME, cruise_speed_m_s=5.0)
        else:
            plan = Plan(items=[PlanItem(NAV_WAYPOINT, 3, at(n, e, 0.0)) for n, e in square], home=DEFAULT_HOME,
                        cruise_speed_m_s=3.0)
        path = os.path.join(tmp, f"{kind}-{i}-x{laps}.plan")
        write_plan(path, plan)
        paths.append(path)
    return paths


def laps_for(kind, sim_s):
    """Laps of the square that keep a vehicle on its mission for sim_s."""
    return int(sim_s / (25.0 if kind == "heli" else 35.0)) + 1


# --- one stack, measured from outside --------------------------------------------------------------
def descendants(pid):
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            with open(f"/proc/{p}/task/{p}/children") as f:
                todo += [int(c) for c in f.read().split()]
        except FileNotFoundError:
            pass
    return out


def cpu_s(pids):
    total = 0
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])
        except (FileNotFoundError, ProcessLookupError):
            pass
    return total / TICK


def memory_kib(pid):
    """(RSS, PSS, USS) of a process in KiB (/proc/<pid>/smaps_rollup)."""
    values = {}
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 2 and parts[0].endswith(":"):
                values[parts[0][:-1]] = int(parts[1])
    return values["Rss"], values["Pss"], values.get("Private_Clean", 0) + values.get("Private_Dirty", 0)


class Stack:
    """`bridge up` as a subprocess with a log file; its measurements once it is up."""

    def __init__(self, tmp, vehicles, speedup, duration, offset, plant_link="hosted", missions=(), sysid_base=None):
        self.log_path = os.path.join(tmp, f"stack-{offset}-{plant_link}.log")
        kinds = vehicles
        counts = {}
        for kind in kinds:
            counts[kind] = counts.get(kind, 0) + 1
        spec = ",".join(f"{k}*{n}" for k, n in counts.items())
        cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", spec, "--speedup", str(speedup),
               "--duration", str(duration), "--instance-offset", str(offset), "--gcs-port", str(15000 + offset),
               "--param-dir", os.path.join(tmp, f"params-{offset}"), "--plant-link", plant_link, "--quiet"]
        if sysid_base is not None:
            cmd += ["--sysid-base", str(sysid_base)]
        for i, path in enumerate(missions):
            cmd += ["--mission", f"{i}={path}"]
        if missions:
            cmd.append("--autostart")
        self.n = len(kinds)
        self.log = open(self.log_path, "w")
        self.started = time.monotonic()
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT)
        self.up_s = None

    def text(self):
        with open(self.log_path) as f:
            return f.read()

    def wait_up(self, timeout=300):
        """Seconds from the command to every autopilot up (None if it failed)."""
        while time.monotonic() - self.started < timeout and self.proc.poll() is None:
            if "autopilots up in" in self.text():
                self.up_s = time.monotonic() - self.started
                return self.up_s
            time.sleep(0.05)
        return None

    def finish(self, timeout=600):
        """The stack's own real-time factor over its run (None if it failed)."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()
        found = re.search(r"\(simulated ([0-9.]+)x real time\)", self.text())
        return float(found.group(1)) if found and self.proc.returncode == 0 else None

    def autopilots(self):
        server = next((c for c in descendants(self.proc.pid)[1:]
                       if "forkserver" in open(f"/proc/{c}/cmdline").read()), None)
        return [] if server is None else descendants(server)[1:]


def max_speed_rtf(tmp, kind, plant_link, offset, sim_s):
    plan = mission_files(tmp, [kind], laps_for(kind, sim_s))
    stack = Stack(tmp, [kind], "max", sim_s, offset, plant_link, plan)
    stack.wait_up()
    return stack.finish()


def cpu_per_vehicle(tmp, kind, plant_link, offset, n=4, window_s=20.0):
    """% of one core per vehicle at --speedup 1, the world's share included."""
    kinds = [kind] * n
    stack = Stack(tmp, kinds, 1, window_s + 12, offset, plant_link,
                  mission_files(tmp, kinds, laps_for(kind, window_s + 12)))
    if stack.wait_up() is None:
        stack.finish()
        return None
    time.sleep(6.0)                                   # the missions under way
    pids = descendants(stack.proc.pid)
    before, t0 = cpu_s(pids), time.monotonic()
    time.sleep(window_s)
    used, wall = cpu_s(pids) - before, time.monotonic() - t0
    stack.finish()
    return 100.0 * used / wall / n


def held_at_real_time(tmp, kinds, plant_link, offset, sim_s=60.0, measure_memory=False):
    """(real-time factor, start-up s, memory figures or None) of a stack of these vehicles at 1x."""
    stack = Stack(tmp, kinds, 1, sim_s, offset, plant_link, mission_files(tmp, kinds, laps_for(kinds[0], sim_s)))
    up = stack.wait_up(timeout=240)
    memory = None
    if up is not None and measure_memory:
        time.sleep(10.0)
        pilots = stack.autopilots()
        figures = [memory_kib(p) for p in pilots]
        whole = sum(memory_kib(p)[1] for p in descendants(stack.proc.pid))
        memory = {"autopilots": len(pilots), "rss_mib": statistics.median(r for r, _, _ in figures) / 1024,
                  "uss_mib": statistics.median(u for _, _, u in figures) / 1024, "pss_total_mib": whole / 1024}
    return stack.finish(), up, memory


def several_stacks_held(tmp, kind, stacks, per_stack, offset0, sim_s=60.0):
    """Real-time factors of several stacks side by side (past the 254 system ids of one: each stack
    is its own MAVLink network, on its own GCS port, with system ids from 1)."""
    kinds = [kind] * per_stack
    running = []
    for k in range(stacks):
        offset = offset0 + k * per_stack
        sub = os.path.join(tmp, f"stack{k}")
        os.makedirs(sub, exist_ok=True)
        running.append(Stack(sub, kinds, 1, sim_s, offset, "hosted", mission_files(sub, kinds, laps_for(kind, sim_s)),
                             sysid_base=1))
    for stack in running:
        stack.wait_up(timeout=240)
    return [stack.finish() for stack in running]


# --- the figures ----------------------------------------------------------------------------------
def fmt(value, spec="{:.1f}"):
    return "failed" if value is None else spec.format(value)


def run(quick=False):
    tmp = tempfile.mkdtemp(prefix="bench-speed-")
    sim_s = 30 if quick else 60
    rtf_sim_s = 60 if quick else 120
    failures = 0
    print(f"\n[speed] one vehicle flying a mission for {rtf_sim_s} s at --speedup max, on one core (median of 3; "
          "hosted and the previous design interleaved)")
    for kind, target, ref in (("heli", 100.0, ARDUPILOT["heli_rtf"]), ("rover", 250.0, ARDUPILOT["rover_rtf"])):
        hosted, linked = [], []
        for k in range(3):
            hosted.append(max_speed_rtf(tmp, kind, "hosted", 120 + 2 * k, rtf_sim_s))
            linked.append(max_speed_rtf(tmp, kind, "mavlink", 121 + 2 * k, rtf_sim_s))
        h = statistics.median(x or 0.0 for x in hosted)
        m = statistics.median(x or 0.0 for x in linked)
        ok = h >= target
        failures += int(not ok)
        print(f"  {kind:<6} {h:7.1f} x  (runs {', '.join(fmt(x) for x in hosted)}; target >= {target:g}x)   "
              f"{verdict(ok)}")
        print(f"  {'':<6} {m:7.1f} x  previous design, same run (runs {', '.join(fmt(x) for x in linked)}); "
              f"hosted / previous {h / m if m else math.nan:.1f}")
        print(f"  {'':<6} ArduPilot SITL here: {ref}")
    print("\n[speed] CPU per vehicle at --speedup 1 (four on missions; world, fork server and autopilots; "
          "% of one core)")
    for kind, target, ref in (("heli", 1.5, ARDUPILOT["heli_cpu"]), ("rover", 0.5, ARDUPILOT["rover_cpu"])):
        hosted = cpu_per_vehicle(tmp, kind, "hosted", 130)
        linked = cpu_per_vehicle(tmp, kind, "mavlink", 135)
        ok = hosted is not None and hosted <= target
        failures += int(not ok)
        print(f"  {kind:<6} {fmt(hosted, '{:5.2f}')} %  (target <= {target:g} %)   {verdict(ok)}")
        print(f"  {'':<6} {fmt(linked, '{:5.2f}')} %  previous design, same run; ArduPilot SITL here: {ref}")
    print(f"\n[speed] vehicles held at real time ({sim_s:.0f} s at --speedup 1, simulated/wall >= 0.98)")
    helis = 50 if quick else 100
    factor, up, memory = held_at_real_time(tmp, ["heli"] * helis, "hosted", 140, sim_s, measure_memory=True)
    ok = factor is not None and factor >= 0.98
    failures += int(not ok)
    print(f"  {helis} helicopters    {fmt(factor, '{:.3f}')} x real time   (target >= 100 helicopters)   "
          f"{verdict(ok and helis >= 100)}")
    rovers_per_stack, stacks = (100, 1) if quick else (150, 2)
    factors = several_stacks_held(tmp, "rover", stacks, rovers_per_stack, 300, sim_s)
    ok = all(f is not None and f >= 0.98 for f in factors)
    failures += int(not ok)
    print(f"  {stacks * rovers_per_stack} rovers        {', '.join(fmt(f, '{:.3f}') for f in factors)} x real time "
          f"({stacks} stack{'s' if stacks > 1 else ''} of {rovers_per_stack}: system ids stop at 254; "
          f"target >= 300 rovers)   {verdict(ok and stacks * rovers_per_stack >= 300)}")
    for n in (8, 12, 16):
        old, _, _ = held_at_real_time(tmp, ["heli"] * n, "mavlink", 150 + 2 * n, sim_s)
        print(f"  {n} helicopters, previous design: {fmt(old, '{:.3f}')} x real time"
              f"{'' if old is not None and old >= 0.98 else '  (not held)'}")
    print(f"  ArduPilot SITL here: {ARDUPILOT['held']}")
    print(f"\n[speed] memory and start-up of the {helis}-helicopter stack")
    if memory:
        total_gib = memory["pss_total_mib"] / 1024
        ok = total_gib * 100 / helis <= 8.0
        failures += int(not ok)
        print(f"  per autopilot: RSS {memory['rss_mib']:.1f} MiB, USS (its own pages) {memory['uss_mib']:.1f} MiB "
              f"(median of {memory['autopilots']}); ArduPilot SITL here: {ARDUPILOT['memory']}")
        print(f"  the whole stack (PSS, shared pages counted once): {memory['pss_total_mib']:.0f} MiB = "
              f"{total_gib:.2f} GiB for {helis} (target <= 8 GiB for 100)   {verdict(ok)}")
    else:
        failures += 1
        print("  the stack did not come up   MISSED")
    ok = up is not None and up < 30.0 * helis / 100
    failures += int(not ok)
    print(f"  start-up of {helis} autopilots: {fmt(up)} s from the command (target < 30 s for 100)   {verdict(ok)}")
    return failures
