"""`bridge up --cpu`: at --speedup max a lone vehicle and the world take turns, so they share one
core (bridge/cores.py); several vehicles, paced stacks and --cpu all are left to the kernel; a bad
core is refused."""
import os
import re
import subprocess
import sys

from .conftest import ROOT, start_stack


def allowed_cores(pid):
    with open(f"/proc/{pid}/status") as f:
        text = re.search(r"Cpus_allowed_list:\s*(\S+)", f.read()).group(1)
    cores = set()
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        cores.update(range(int(lo), int(hi or lo) + 1))
    return cores


def children(pid):
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(c) for c in f.read().split()]


def stack_processes(pid):
    """bridge up, its fork server and the autopilots the server forked (the recorder aside)."""
    server = next(c for c in children(pid) if "forkserver" in open(f"/proc/{c}/cmdline").read())
    return [pid, server, *children(server)]


def test_one_vehicle_at_max_speed_shares_one_core(tmp_path):
    stack = start_stack(tmp_path, vehicles=("rover",), speedup="max")
    try:
        processes = stack_processes(stack.proc.pid)
        assert len(processes) == 3
        if len(os.sched_getaffinity(0)) > 1:
            core = int(re.search(r"on core (\d+)", stack.log()).group(1))
            for pid in processes:
                assert allowed_cores(pid) == {core}
        else:
            assert "on core" not in stack.log()
    finally:
        stack.stop()


def test_more_vehicles_paced_stacks_and_all_are_left_to_the_kernel(tmp_path):
    # Several vehicles compute their steps at the same time: every core helps them.
    everywhere = os.sched_getaffinity(0)
    for vehicles, speedup, extra in ((("rover", "heli"), "max", ()), (("rover",), "4", ()),
                                     (("rover",), "max", ("--cpu", "all"))):
        stack = start_stack(tmp_path, vehicles=vehicles, speedup=speedup, extra=extra)
        try:
            assert "on core" not in stack.log()
            for pid in stack_processes(stack.proc.pid):
                assert allowed_cores(pid) == everywhere
        finally:
            stack.stop()


def test_a_core_we_may_not_use_is_refused():
    out = subprocess.run([sys.executable, "-m", "bridge", "up", "--cpu", "4096"], cwd=ROOT,
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 2
    assert "--cpu 4096: this process may run on cores" in out.stderr
