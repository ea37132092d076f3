"""Recording overhead (issue: records): the real-time factor of the rover mission of `make demo` at
--speedup max without and with recording (every link, both ends of the plant link, ground truth at
50 Hz), measured in one run, interleaved, so that machine load hits both alike; medians of 8 runs
each. Target: < 15 % slower.

Wall-clock figures on a shared 2-core machine are noisy; the CPU seconds per simulated second of each
process are printed too (the tap's own cost shows there, whatever else the machine is doing)."""
import math
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from bridge.ports import ports_for
from bridge.sensors import SensorNoise
from bridge.world import VehicleSpec, World
from records.session import RunRecording

from .harness import pin_like_bridge_up, process_cpu_s

NAME = "recording"
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PLAN = os.path.join(ROOT, "missions", "ugv_course9.plan")
HOME = (39.6766, -104.9619, 1640.0)
TARGET_SLOWDOWN = 0.15


def _children_cpu_s():
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed_run(sim_s, record_dir, offset):
    """One headless mission run: its real-time factor and CPU seconds per simulated second."""
    ports = ports_for(0, offset, 15000 + offset)
    world = World([VehicleSpec("rover", ports.plant_tcp)], home=HOME, seed=0, speedup=math.inf,
                  noise=SensorNoise.preset("default"), log=lambda text: None)
    params = tempfile.mkdtemp(prefix="bench-rec-params-")
    recording = RunRecording(world, record_dir, [ports.sysid], home=HOME) if record_dir else None
    cmd = [sys.executable, "-m", "firmware_sim", "--instance", str(ports.instance), "--sysid", str(ports.sysid),
           "--gcs-port", str(ports.gcs_udp), "--param-file", os.path.join(params, "p.json"),
           "--mission", PLAN, "--autostart"] + (["--tap", recording.tap_address] if recording else [])
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
    saved, _ = pin_like_bridge_up(proc.pid)          # the recorder, started before, stays free
    result = {}
    try:
        world.wait_for_autopilots(20)
        wall0, cpu0, child0 = time.perf_counter(), time.process_time(), process_cpu_s(proc.pid)
        world.run(duration_s=sim_s)
        result["rtf"] = sim_s / (time.perf_counter() - wall0)
        result["world_cpu"] = (time.process_time() - cpu0) / sim_s
        result["autopilot_cpu"] = (process_cpu_s(proc.pid) - child0) / sim_s
    finally:
        os.sched_setaffinity(0, saved)
        proc.terminate()
        proc.wait()
        world.close()
        shutil.rmtree(params, ignore_errors=True)
    if recording:
        before = _children_cpu_s()
        files = recording.stop()
        result["recorder_cpu"] = (_children_cpu_s() - before) / sim_s
        m = recording.manifest()
        result.update(frames=m["frames"], truth=m["truth_samples"], lost=m["lost_tap_datagrams"],
                      dropped=recording.world_tap.dropped, bytes=sum(os.path.getsize(p) for p in files))
    return result


def _list(runs):
    return ", ".join(f"{r['rtf']:.1f}" for r in runs)


def run(quick=False):
    sim_s = 40
    pairs = 3 if quick else 8
    tmp = tempfile.mkdtemp(prefix="bench-recording-")
    plain, recorded = [], []
    for k in range(pairs):          # ABBA order: a drift in machine load hits both alike
        first_plain = k % 2 == 0
        for record in ((False, True) if first_plain else (True, False)):
            if record:
                recorded.append(timed_run(sim_s, os.path.join(tmp, f"run{k}"), 45))
            else:
                plain.append(timed_run(sim_s, None, 44))
    med = lambda runs, key: statistics.median(r[key] for r in runs)
    base, rec = med(plain, "rtf"), med(recorded, "rtf")
    slowdown = 1.0 - rec / base
    ok = slowdown < TARGET_SLOWDOWN
    print(f"\n[recording] real-time factor of the ugv_course9 mission at --speedup max, {sim_s} s simulated, "
          f"{pairs} interleaved pairs (target: recording < {TARGET_SLOWDOWN * 100:.0f} % slower)")
    print(f"  without recording  {base:6.1f} x   (runs: {_list(plain)})")
    print(f"  with recording     {rec:6.1f} x   (runs: {_list(recorded)})")
    print(f"  slowdown {slowdown * 100:5.1f} %   {'ok' if ok else 'MISSED'}")
    print(f"  CPU s per simulated s (medians): world {med(plain, 'world_cpu'):.4f} -> {med(recorded, 'world_cpu'):.4f}, "
          f"autopilot {med(plain, 'autopilot_cpu'):.4f} -> {med(recorded, 'autopilot_cpu'):.4f}, "
          f"recorder process {med(recorded, 'recorder_cpu'):.4f} (not pinned)")
    last = recorded[-1]
    print(f"  last recorded run: {last['frames']} frames, {last['truth']} truth samples, "
          f"{last['bytes'] / 1e6:.2f} MB on disk; taps dropped by the world {last['dropped']}, "
          f"tap datagrams lost {last['lost']}")
    shutil.rmtree(tmp, ignore_errors=True)
    return int(not ok)


if __name__ == "__main__":
    sys.exit(run(quick="--quick" in sys.argv))
