"""The compiled parts: the plant library (bridge/plants/c) and the autopilot's fast loop
(firmware_sim/c), each a shared library reached through ctypes. Everything else is in pyproject.toml.

Built in place by `make install` (`python setup.py build_ext --inplace`) and by any pip install.
"""
import glob

from setuptools import Extension, setup

# IEEE arithmetic only: no fused multiply-add contraction, so a run is bit-for-bit the same on
# every machine; -fno-math-errno lets sqrt compile to one instruction (errno is never read).
CFLAGS = ["-O2", "-std=c11", "-ffp-contract=off", "-fno-math-errno", "-Wall", "-Wextra",
          "-Wno-unused-parameter"]

setup(ext_modules=[
    Extension("bridge.plants._plantlib", sorted(glob.glob("bridge/plants/c/*.c")),
              depends=sorted(glob.glob("bridge/plants/c/*.h")), extra_compile_args=CFLAGS, libraries=["m"]),
    Extension("firmware_sim._kernels", sorted(glob.glob("firmware_sim/c/*.c")),
              depends=sorted(glob.glob("firmware_sim/c/*.h") + glob.glob("bridge/plants/c/*.h")),
              include_dirs=["bridge/plants/c"], extra_compile_args=CFLAGS, libraries=["m"]),
])
