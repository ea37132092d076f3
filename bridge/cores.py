"""Which CPU cores a lockstep stack runs on (`bridge up --cpu`).

At --speedup max a single vehicle and the world never compute at the same time: each waits for the
other's message at every co-simulation step (or every cycle on the simulator link). On one core a
hand-over is a plain context switch (~10 us); across two cores each one wakes an idle core (~60 us
of CPU and ~130 us of wall time per round trip on these machines). So a one-vehicle stack running as
fast as it can is kept on one core. With more vehicles they run their steps at the same time, and
every core there is helps: placement is left to the kernel, as it is for a paced stack.
"""
import os


def parse_cpu(text: str):
    """--cpu: 'auto', 'all' or a core number."""
    if text in ("auto", "all"):
        return text
    try:
        core = int(text)
    except ValueError:
        raise ValueError(f"--cpu wants auto, all or a core number, not {text!r}") from None
    if core not in available():
        raise ValueError(f"--cpu {core}: this process may run on cores {sorted(available())}")
    return core


def available():
    return os.sched_getaffinity(0)


def choose(cpu, fast_lockstep: bool, vehicles: int = 1):
    """The core to pin the world and its autopilots to, or None to leave placement to the kernel."""
    if cpu == "all":
        return None
    if cpu == "auto":
        # The last allowed core: clients started before the stack (a test, MAVSDK's server) tend
        # to sit on the first ones.
        alone = fast_lockstep and vehicles == 1 and len(available()) > 1
        return max(available()) if alone else None
    return cpu


def pin(pid: int, core) -> None:
    """Keep process pid (0: this one) on one core; no-op for None."""
    if core is not None:
        os.sched_setaffinity(pid, {core})
