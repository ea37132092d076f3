"""The compiled (numba) kernels compute what their Python source says: a closed-loop helicopter
flight (plant, sensors, estimator, controller in one process, as tests/test_heli_control.py flies
them) gives the same trajectory compiled and with NUMBA_DISABLE_JIT=1, where the same functions
run as plain Python."""
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

FLIGHT = r"""
import json, math
from tests.test_heli_control import HeliSim, climb
from firmware_sim.setpoint import Setpoint
sim = HeliSim(seed=4)
sim.run(Setpoint("ground"), 0.5)
sp, duration, target = climb(sim, 6.0)
sim.run(sp, 4.0 + duration)                          # spool-up, lift-off, climb
sim.run(Setpoint("trajectory", target_ned=(target[0] + 3.0, target[1], target[2]), yaw_rad=0.6), 3.0)
sim.ctl.rate_setpoint_override = (0.3, 0.0, 0.0)    # the rate reference-model path
sim.run(Setpoint("trajectory", target_ned=target), 0.5)
print(json.dumps({"plant": sim.plant.get_state(), "anchors": sim.plant._anchors.tolist(),
                  "q": sim.est.q, "bias": sim.est.gyro_bias, "pos": sim.est.pos,
                  "controls": sim.controls[:5], "inner": sim.ctl.inner.tolist()}))
"""


def fly(disable_jit):
    env = dict(os.environ, NUMBA_DISABLE_JIT="1" if disable_jit else "0")
    out = subprocess.run([sys.executable, "-c", FLIGHT], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_compiled_flight_matches_the_python_source():
    compiled, interpreted = fly(False), fly(True)
    assert compiled["plant"][2] < -4.0                 # it did climb: the comparison covers flight
    for name in compiled:
        for a, b in zip(compiled[name], interpreted[name], strict=True):
            assert abs(a - b) <= 1e-9 * max(1.0, abs(b)), (name, a, b)
