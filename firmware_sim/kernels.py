"""The autopilot's compiled (numba) kernels: the estimator's filters and the helicopter's inner loops.

`python -m firmware_sim.kernels` compiles them into numba's on-disk cache (make install does), so
the first autopilot started afterwards loads them in milliseconds instead of compiling for
seconds. Each process also warms them up when its estimator and controller are built, never
inside a control cycle.
"""
import argparse
import time

from . import estimator_kernel
from .heli import inner_loop


def warm_up_all():
    estimator_kernel.warm_up()
    inner_loop.warm_up()


def main(argv=None):
    argparse.ArgumentParser(prog="python -m firmware_sim.kernels", description=__doc__.split("\n\n")[0]).parse_args(argv)
    started = time.perf_counter()
    warm_up_all()
    print(f"autopilot kernels compiled or loaded from the cache in {time.perf_counter() - started:.1f} s")


if __name__ == "__main__":
    main()
