"""The compiled loop (firmware_sim/c/loop.c) flies what the cycle-by-cycle path flies.

A helicopter hosted in its autopilot's process runs every 400 Hz cycle between two runs of the
Python outer layer in one compiled call: inner loops, plant step, sensors, estimator. The same
functions also run one call per cycle, driven from Python, on the PX4 simulator link. Here one
closed loop (plant, sensors, estimator, controller in one process, as tests/test_heli_control.py
flies them) is flown both ways from the same seed: the trajectories must be equal bit for bit,
through spool-up, take-off, a translation with a yaw change, a rate override and a landing, with
blocks cut short where a co-simulation step would end.
"""
import ctypes

import numpy as np

from bridge.hosted import CoopPlant, CoopVehicle, KIND_CODE, _vehicle_abi
from firmware_sim import kernels
from firmware_sim.setpoint import Setpoint
from tests.test_heli_control import DT, HeliSim, Msg

PERIOD_US = 2500


def cycle_time_s(cycle):
    """A cycle's time as the autopilot has it: from integer microseconds (HIL_SENSOR.time_usec)."""
    return cycle * PERIOD_US * 1e-6


def cycle_dt(cycle):
    """The time since the last cycle, as the autopilot derives it (and the compiled loop too);
    before the first, the autopilot's nominal 0.01 s."""
    return max(cycle_time_s(cycle) - cycle_time_s(cycle - 1), 1e-4) if cycle else 0.01


class CompiledHeliSim(HeliSim):
    """HeliSim whose cycles run in the compiled loop, blocks of the outer-loop period, cut every
    `step_cycles` cycles (a co-simulation step)."""

    def __init__(self, seed, step_cycles):
        super().__init__(seed=seed)
        self.vehicle = CoopVehicle(KIND_CODE["heli"], ctypes.cast(self.plant.c_plant(), ctypes.c_void_p),
                                   ctypes.cast(self.sensors.c_imu(), ctypes.c_void_p))
        self.abi = CoopPlant()
        _vehicle_abi(ctypes.byref(self.vehicle), ctypes.byref(self.abi))
        self.out = np.zeros(16)
        est = self.est
        self.loop = kernels.Cycles(plant=ctypes.addressof(self.abi), est=est.ptr, hist=est.hist_ptr,
                                   est_params=est.params_ptr, controls=kernels.pointer(self.out), sample=est.sample_ptr,
                                   heli_s=self.ctl.inner_ptr, period_us=PERIOD_US, period_s=DT)
        self.cycle = 0
        self.step_cycles = step_cycles
        self.left, self.active = 0, False
        self._first_sample()

    def _first_sample(self):
        """The sample of cycle 0, as the end of a compiled run leaves it for the next one."""
        est = self.est
        est.sample[:] = self.sensors.imu_array(self.plant.truth_array(), DT)
        kernels.est_sample(est.ptr, est.hist_ptr, est.params_ptr, est.sample_ptr, 0.0)
        est.changed()

    def run(self, sp, seconds, each=None):
        end = self.cycle + int(round(seconds / DT))
        while self.cycle < end:
            self.t = cycle_time_s(self.cycle)
            est, ctl = self.est, self.ctl
            est.after_samples(self._gps(self.plant.truth), self.t)
            step_left = self.step_cycles - self.cycle % self.step_cycles
            if self.left:
                n, begun = min(self.left, step_left, end - self.cycle), False
                self.left -= n
            else:
                self.active = ctl.start_cycle(sp(self.t) if callable(sp) else sp, est, cycle_dt(self.cycle))
                n, begun = (ctl.inner_cycles_left() if self.active else ctl.outer_div), self.active
                if n > min(step_left, end - self.cycle):
                    self.left, n = n - min(step_left, end - self.cycle), min(step_left, end - self.cycle)
            if self.active:
                self.loop.heli_g = ctl.gains_ptr
            else:
                self.out[:5] = 0.0
            kernels.run_cycles(self.loop.address, self.cycle * PERIOD_US, n, self.active, begun)
            est.changed()
            if self.active:
                ctl.inner_cycles_done(n - 1 if begun else n)
            self.cycle += n
            self.t = cycle_time_s(self.cycle)


class SteppedHeliSim(HeliSim):
    """HeliSim cycle by cycle as the simulator link drives it, with the sensors as float64 (no wire)."""

    cycle = 0

    def sample(self):
        m = self.sensors.imu_array(self.plant.truth_array(), DT)
        return Msg(xacc=m[0], yacc=m[1], zacc=m[2], xgyro=m[3], ygyro=m[4], zgyro=m[5], xmag=m[6], ymag=m[7],
                   zmag=m[8], abs_pressure=m[9], pressure_alt=m[10], temperature=m[11])

    def last_sample(self):
        """The next cycle's sensors, estimated: where a compiled run stops (its outer layer runs next)."""
        self.est.update(self.sample(), None, None, cycle_time_s(self.cycle))

    def step(self, sp):
        self.t = cycle_time_s(self.cycle)
        gps = self._gps(self.plant.truth)
        self.est.update(self.sample(), gps, None, self.t)
        self.controls = self.ctl.update(sp, self.est, cycle_dt(self.cycle))
        self.plant.step(self.controls, DT)
        self.cycle += 1
        self.t = cycle_time_s(self.cycle)


def climb_from_origin(alt_m, start_s, rate=1.5):
    """A vertical ramp from the ground at the origin (fixed, not from an estimate: the two paths
    sample their estimates one cycle apart)."""
    duration = alt_m / rate

    def sp(t):
        s = min(t - start_s, duration)
        return Setpoint("trajectory", target_ned=(0.0, 0.0, -rate * s),
                        velocity_ned=(0.0, 0.0, -rate if t - start_s < duration else 0.0), yaw_rad=0.0)
    return sp, duration, (0.0, 0.0, -alt_m)


def fly(sim):
    sim.run(Setpoint("ground"), 0.5)
    sp, duration, target = climb_from_origin(6.0, sim.t)
    sim.run(sp, 4.0 + duration)                          # spool-up, lift-off, climb
    climbed_to = sim.plant.pos[2]
    sim.run(Setpoint("trajectory", target_ned=(target[0] + 3.0, target[1], target[2]), yaw_rad=0.6), 3.0)
    sim.ctl.rate_setpoint_override = (0.3, 0.0, 0.0)    # the rate reference-model path
    sim.run(Setpoint("trajectory", target_ned=target), 0.5)
    sim.ctl.rate_setpoint_override = None
    sim.run(Setpoint("land"), 8.0)
    if isinstance(sim, SteppedHeliSim):
        sim.last_sample()
    return {"plant": sim.plant.get_state(), "est": sim.est.s.tolist(), "inner": sim.ctl.inner.tolist(),
            "hist": sim.est.hist.ravel().tolist(), "climbed_to": climbed_to}


def test_compiled_loop_flies_the_cycle_by_cycle_trajectory_bit_for_bit():
    stepped = fly(SteppedHeliSim(seed=4))
    assert stepped["climbed_to"] < -4.0              # it did fly: the comparison covers flight
    assert stepped["plant"][2] > stepped["climbed_to"] + 2.0       # and came down again
    for step_cycles in (8, 7):        # 8: a 50 Hz co-simulation step; 7: blocks cut mid-way
        compiled = fly(CompiledHeliSim(seed=4, step_cycles=step_cycles))
        for name in stepped:
            assert np.array_equal(compiled[name], stepped[name], equal_nan=True), (step_cycles, name)

