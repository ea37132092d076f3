"""The autopilot's control cycles, paced by its plant (DESIGN 3). Two plants, one cycle:

  SimulatorCycles  the PX4 simulator MAVLink API (plant_link.py, TCP 4560+i): one cycle per
                   HIL_SENSOR, answered with HIL_ACTUATOR_CONTROLS (X-Plane, external simulators,
                   `bridge up --plant-link mavlink`).
  HostedCycles     a plant hosted in this process (bridge/hosted.py): the world grants a
                   co-simulation step, and the compiled loop (kernels.run_cycles) runs every sensor
                   cycle of it against the plant, returning to Python only where the outer layer runs.

A cycle's Python part (Autopilot.cycle_start / outer_layer) is the same in both: the slower sensors
(GPS, landing camera, battery), home, failsafes, the navigator and the outer loops. On the simulator
link it runs every cycle; with a hosted plant it runs where the outer loops are due (100 Hz on the
helicopter, every 50 Hz cycle on the rover), the compiled loop running the cycles between.
"""
import math
import time

import numpy as np

from . import kernels

PLANT_LOST_AFTER_S = 1.0          # wall clock without a cycle (the simulator is a wall-clock peer)


class SimulatorCycles:
    """One control cycle per HIL_SENSOR from a simulator on the plant link."""

    def __init__(self, ap, link):
        self.ap = ap
        self.link = link
        self.pending_gps = None
        self.last_truth = None
        self.last_sensor_wall = None     # wall time of the last HIL_SENSOR (the simulator is a wall-clock peer)
        self.fd = None                   # the link's socket as watched (it may be closed by now)

    @property
    def connected_once(self):
        return self.link.connected_once

    def housekeeping(self, now_wall):
        """Reconnect; True while the plant is lost."""
        link = self.link
        if not link.connected:
            if link.try_connect(now_wall):
                self.fd = link.sock.fileno()
                self.ap.watch(self.fd, self.on_readable)
            return True
        return self.last_sensor_wall is not None and now_wall - self.last_sensor_wall > PLANT_LOST_AFTER_S

    def on_readable(self):
        link, ap = self.link, self.ap
        if link.connected:
            for msg in link.receive():
                msg_id = msg.get_msgId()
                if msg_id == 107:                                  # HIL_SENSOR: every cycle
                    self.cycle(msg)
                elif msg_id == 113:                                # HIL_GPS
                    self.pending_gps = msg
                    ap.last_gps = msg
                elif msg_id == 115:                                # HIL_STATE_QUATERNION
                    self.last_truth = msg
                elif msg_id == 147:                                # BATTERY_STATUS
                    ap.battery(msg)
                elif msg_id == 149:                                # LANDING_TARGET: the downward camera
                    ap.landing_target(msg)
        if not link.connected and self.fd is not None:
            ap.unwatch(self.fd)
            self.fd = None

    def cycle(self, sensor):
        ap = self.ap
        started = time.perf_counter()
        self.last_sensor_wall = time.monotonic()
        dt = ap.cycle_start(sensor.time_usec)
        wants_truth = bool(ap.params["SITL_EST_TRUTH"])
        if wants_truth != self.link.truth_every_cycle:
            self.link.want_truth_every_cycle(wants_truth, dt)
        ap.est.update(sensor, self.pending_gps, self.last_truth, ap.clock.sim_s)
        self.pending_gps = None
        ap.vehicle_checks()
        ap.navigate()
        controls = ap.controller.update(ap.setpoint, ap.est, dt)
        ap.controls_changed(controls)
        self.link.send_actuators(sensor.time_usec, controls, ap.state.armed)
        ap.telemetry.tick()
        ap.account_load(time.perf_counter() - started, dt)

    def close(self):
        self.link.close("autopilot stopping")


class HostedCycles:
    """Every control cycle of each co-simulation step the world grants a plant hosted in this process."""

    def __init__(self, ap, plant):
        self.ap = ap
        self.plant = plant
        self.connected_once = True
        self.gone = False
        self.controls = [0.0] * 16       # what the vehicle holds (the last the loops wrote)
        self.block_left = 0              # cycles of a block a step's end cut short (they run next)
        self.block_active = False
        self.heli = ap.kind == "heli"
        est = ap.est
        self.compiled_controls = np.zeros(16)
        self.compiled = kernels.Cycles(plant=plant.abi, est=est.ptr, hist=est.hist_ptr, est_params=est.params_ptr,
                                       controls=kernels.pointer(self.compiled_controls), sample=est.sample_ptr,
                                       period_us=plant.period_us, period_s=plant.period_s)
        self.compiled_address = self.compiled.address
        self.heli_gains = None           # the gain array the compiled loop points at
        ctl = ap.controller
        if self.heli:
            self.compiled.heli_s = ctl.inner_ptr
        else:
            self.compiled.rover_s, self.compiled.rover_g, self.compiled.rover_sp = ctl.s_ptr, ctl.g_ptr, ctl.sp_ptr
        self.fd = plant.fileno()
        self.next_grant_due = None       # wall time by which the world should grant the next steps
        ap.watch(self.fd, self.on_readable)

    def housekeeping(self, now_wall):
        """True while the plant is lost: the world closed the link, or the next grant is more than
        PLANT_LOST_AFTER_S late (the world paces a batch of steps over a wall time it says)."""
        if self.gone:
            return True
        return self.next_grant_due is not None and now_wall > self.next_grant_due + PLANT_LOST_AFTER_S

    def on_readable(self):
        steps = self.plant.receive()
        if steps:
            self.next_grant_due = time.monotonic() + steps[-1].pace_s
        if steps is None:
            if not self.gone:
                self.gone = True
                self.ap.log(f"[{self.ap.kind}{self.ap.state.sysid}] the world closed the co-simulation link")
                self.ap.unwatch(self.fd)
                self.ap.stop()
            return
        for step in steps:
            self.run(step)

    def run(self, grant):
        """Every control cycle of a grant (one co-simulation step or several); each step's end, and
        then the grant's, go back to the world."""
        ap, plant = self.ap, self.plant
        started = time.perf_counter()
        cycle, end = grant.first_cycle, grant.first_cycle + grant.cycles
        period_us, step_cycles = plant.period_us, grant.step_cycles
        while cycle < end:
            now_us = cycle * period_us
            dt = ap.cycle_start(now_us)
            # A block stops at a step's end where the world wants that step's truth, else at the grant's;
            # and where a telemetry stream is due. Such a cut changes nothing else: the slower sensors
            # and the outer layer run where a block begins, not where one is cut.
            step_left = (step_cycles - (cycle - grant.first_cycle) % step_cycles) if grant.every_step else end - cycle
            limit = min(step_left, self._cycles_until(ap.telemetry.next_any_due, now_us, period_us))
            if self.block_left:
                n, active, begun = min(self.block_left, limit), self.block_active, False
                self.block_left -= n
            else:
                self._slow_sensors(now_us)
                n, active = self._outer_layer(dt)
                begun = active
                if n > limit:
                    self.block_left, n = n - limit, limit
                    self.block_active = active
            self._run_compiled(now_us, n, active, begun)
            ap.last_sensor_t = (now_us + (n - 1) * period_us) * 1e-6
            ap.telemetry.tick()
            cycle += n
            if n == step_left:                       # (the last step's end when only it is reported)
                plant.step_done(grant, cycle, self.controls, ap.state.armed)
        plant.finish(grant, watched=ap.client_watching)
        ap.account_load(time.perf_counter() - started, grant.cycles * plant.period_s)

    @staticmethod
    def _cycles_until(due_s, now_us, period_us):
        """Cycles from now_us until the first cycle that begins at or after due_s (at least 1)."""
        if due_s == math.inf:
            return 1 << 30
        left = math.ceil((due_s * 1e6 - now_us) / period_us - 1e-6)
        return left if left > 1 else 1

    def _slow_sensors(self, now_us):
        """GPS, landing camera, battery: what became due now, then the estimator's GPS part."""
        ap = self.ap
        est = ap.est
        events = self.plant.events(now_us)
        if events is not None:
            gps, target, battery = events
            if gps is not None:
                ap.last_gps = gps
            if target is not None:
                ap.landing_target(target)
            if battery is not None:
                ap.battery(battery)
        else:
            gps = None
        if ap.params["SITL_EST_TRUTH"]:
            if est.truth_origin is None:
                est.start_truth(self.plant.truth_geodetic(), self.plant.truth_ned())
                self.compiled.truth_origin = est.truth_origin_ptr
            est._truth_flags(ap.clock.sim_s)
        else:
            if est.truth_origin is not None:
                est.truth_origin = self.compiled.truth_origin = None
            est.after_samples(gps, ap.clock.sim_s)

    def _outer_layer(self, dt):
        """The cycle's Python part: checks, navigator, controller. Returns (cycles until the outer
        layer runs again, whether the compiled loop runs the vehicle's loops: the helicopter's inner
        loops, the rover's loops)."""
        ap = self.ap
        ap.vehicle_checks()
        ap.navigate()
        ctl = ap.controller
        if not self.heli:
            ctl.set_setpoint(ap.setpoint)
            self.compiled.first_dt = dt
            return ctl.nav_div, True
        if not ctl.start_cycle(ap.setpoint, ap.est, dt):
            controls = self.controls
            controls[0] = controls[1] = controls[2] = controls[3] = controls[4] = 0.0
            self.compiled_controls[:5] = 0.0
            return ctl.outer_div, False
        return ctl.inner_cycles_left(), True

    def _run_compiled(self, now_us, n, active, begun):
        ap = self.ap
        heli = self.heli
        if active and heli:
            ctl = ap.controller
            if ctl.gains is not self.heli_gains:          # reloaded parameters: a new gain array
                self.heli_gains = ctl.gains
                self.compiled.heli_g = ctl.gains_ptr
        kernels.run_cycles(self.compiled_address, now_us, n, active, begun)
        ap.est.changed()
        if active:
            self.controls[0:5] = self.compiled_controls[0:5].tolist()
            ap.controls_changed(self.controls)
            if heli:
                ap.controller.inner_cycles_done(n - 1 if begun else n)
            else:
                ap.controller.cycles_done(n)

    def close(self):
        self.plant.close()
