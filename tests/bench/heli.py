"""Helicopter flight-controller figures (reference vehicle-dynamics.md 11.2), flown in-process with
the closed loop of tests/test_heli_control.py (HeliPlant + SensorSuite with the default noise +
Estimator + HeliController at 400 Hz, no sockets), over many seeds: mean and 95th percentile.

Also the speed of that closed loop against the plant alone, and the cost of one controller update.
"""
import copy
import dataclasses
import math
import statistics
import time

from bridge.wind import Wind
from firmware_sim.setpoint import Setpoint
from tests.test_heli_control import (DT, HeliSim, _rate_step, attitude_step, hover_errors, leg, rms,
                                     take_off)

NAME = "heli"


def verdict(ok):
    return "ok" if ok else "MISSED"


def p95(values):
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(math.ceil(0.95 * len(ordered))) - 1)]


def line(label, values, unit, target=None, fmt="{:.3f}"):
    """One figure: mean and 95th percentile over the seeds, the target and the verdict (on the p95)."""
    mean, high = statistics.mean(values), p95(values)
    text = f"  {label:<44} mean {fmt.format(mean)} {unit}, p95 {fmt.format(high)} {unit}"
    if target is None:
        print(text + "   (reported)")
        return 0
    ok = high <= target
    print(text + f"   target <= {fmt.format(target)} {unit}: {verdict(ok)}")
    return int(not ok)


def fly_seed(seed, quick):
    """All scenarios of one seed, each from a copy of the same hover at 10 m."""
    sim = HeliSim(seed=seed)
    pad_truth = list(sim.plant.pos)
    target = take_off(sim)
    out = {}
    hover_s = 20.0 if quick else 30.0
    # H5: still air
    s = copy.deepcopy(sim)
    calls = [0]
    cost = [0.0]
    update = s.ctl.update

    def timed(sp, est, dt):
        t0 = time.perf_counter()
        result = update(sp, est, dt)
        cost[0] += time.perf_counter() - t0
        calls[0] += 1
        return result
    s.ctl.update = timed
    gps_error = []
    h, own, v = hover_errors(s, target, hover_s, gps_error=gps_error)
    out["hover_rms"], out["hover_max"], out["hover_own"], out["hover_alt"] = rms(h), max(h), rms(own), rms(v)
    out["hover_gps"] = rms(gps_error)
    out["update_us"] = cost[0] / calls[0] * 1e6
    out["hover_col"] = s.ctl.hover_collective
    # H5 with an error-free GPS (the reference's "truth GPS: <= 0.1 m RMS"); IMU, baro, mag as before
    s = copy.deepcopy(sim)
    s.sensors.noise = dataclasses.replace(s.sensors.noise, gps_markov_sigma_m=0.0, gps_white_m=0.0,
                                          gps_vel_noise_m_s=0.0)
    s.sensors.gps_markov = [0.0, 0.0, 0.0]
    s.run(Setpoint("trajectory", target_ned=target, yaw_rad=0.0), 15.0)      # the estimate settles
    h, _, _ = hover_errors(s, target, hover_s)
    out["hover_truth_gps_rms"] = rms(h)
    # H6: 5 m/s mean wind + light Dryden
    s = copy.deepcopy(sim)
    s.plant.wind = Wind(5.0, 270.0, "light", seed=seed + 100, profile="uniform")
    s.run(Setpoint("trajectory", target_ned=target, yaw_rad=0.0), 6.0)
    h, own, v = hover_errors(s, target, hover_s)
    out["wind_rms"], out["wind_max"] = rms(h), max(h)
    out["wind_int"] = max(abs(x) for x in s.ctl.vel_int) / s.params["MPC_XY_VEL_I_LIM"]
    # H1: 30 deg/s rate steps
    for axis, name in ((0, "roll"), (1, "pitch")):
        s = copy.deepcopy(sim)
        (rise, overshoot), final = _rate_step(s, axis, 30.0)
        out[f"rate_{name}_rise"], out[f"rate_{name}_over"] = rise, max(overshoot, 0.0)
        out[f"rate_{name}_ss"] = abs(final - 30.0) / 30.0 * 100.0
    # H2: 10 deg attitude steps
    for axis, name in ((0, "roll"), (1, "pitch")):
        s = copy.deepcopy(sim)
        (rise, overshoot, cross), (t_rise, t_over, t_cross) = attitude_step(s, target, axis, 10.0)
        out[f"att_{name}_over"], out[f"att_{name}_rise"], out[f"att_{name}_cross"] = max(overshoot, 0.0), rise, cross
        out[f"att_{name}_over_truth"] = max(t_over, 0.0)
    # H8: 20 m leg at 5 m/s, cross-track after the first 2 s (reference R3 style)
    s = copy.deepcopy(sim)
    end = (target[0] + 20.0, target[1], target[2])
    sp, total = leg(target, end, 5.0, s.params["MPC_ACC_HOR"], s.t)
    cross = []
    t_start = s.t
    s.run(sp, total + 3.0,
          lambda x: cross.append(x.truth_in_est_frame()[1] - target[1]) if x.t - t_start > 2.0 else None)
    out["xtrack"] = rms(cross)
    final = s.truth_in_est_frame()
    out["arrive"] = math.hypot(final[0] - end[0], final[1] - end[1])
    # landing on the take-off pad with GPS-only guidance
    s = copy.deepcopy(sim)
    landed_at = []

    def each(x):
        if x.ctl.landed and not landed_at:
            landed_at.append((list(x.plant.pos), x.t))
    s.run(Setpoint("land", target_ned=(target[0], target[1], target[2] + 10.0), yaw_rad=0.0), 30.0, each)
    pos = landed_at[0][0] if landed_at else s.plant.pos
    out["land_err"] = math.hypot(pos[0] - pad_truth[0], pos[1] - pad_truth[1])
    out["land_ok"] = bool(landed_at)
    return out


def closed_loop_rtf(seconds):
    """(closed-loop RTF, plant-only RTF, update() us) measured back to back in a trimmed hover."""
    sim = HeliSim(seed=0)
    target = take_off(sim)
    sp = Setpoint("trajectory", target_ned=target, yaw_rad=0.0)
    steps = int(seconds / DT)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step(sp)
    closed = seconds / (time.perf_counter() - t0)
    plant = copy.deepcopy(sim.plant)
    controls = list(sim.controls)
    t0 = time.perf_counter()
    for _ in range(steps):
        plant.step(controls, DT)
    alone = seconds / (time.perf_counter() - t0)
    ctl, est = sim.ctl, sim.est
    t0 = time.perf_counter()
    for _ in range(steps):
        ctl.update(sp, est, DT)
    update_us = (time.perf_counter() - t0) / steps * 1e6
    return closed, alone, update_us


def run(quick=False):
    seeds = list(range(3)) if quick else list(range(10))
    print(f"\n[heli] flight controller, in-process closed loop at 400 Hz, default sensor noise, {len(seeds)} seeds "
          "(reference 11.2; p95 against the target)")
    wall0 = time.perf_counter()
    results = [fly_seed(seed, quick) for seed in seeds]
    wall = time.perf_counter() - wall0
    col = lambda key: [r[key] for r in results]     # noqa: E731
    failures = 0
    print("  H5 hover, still air (truth error: includes the GPS's 0.3 m Gauss-Markov error and estimator drift)")
    failures += line("horizontal RMS", col("hover_rms"), "m", 0.3)
    failures += line("horizontal max", col("hover_max"), "m", 0.8)
    line("the GPS's own correlated error, same moments, RMS", col("hover_gps"), "m")
    line("controller's own error (estimate vs target) RMS", col("hover_own"), "m")
    failures += line("horizontal RMS with an error-free GPS", col("hover_truth_gps_rms"), "m", 0.1)
    line("altitude RMS", col("hover_alt"), "m")
    line("learned H_COL_HOVER (trim 0.4637)", col("hover_col"), "", fmt="{:.4f}")
    print("  H6 hover, 5 m/s wind + light Dryden")
    failures += line("horizontal RMS", col("wind_rms"), "m", 0.5)
    failures += line("horizontal max", col("wind_max"), "m", 1.5)
    failures += line("velocity integrator / its limit", col("wind_int"), "", 0.9, fmt="{:.2f}")
    print("  H1 30 deg/s rate step (truth rate)")
    for name in ("roll", "pitch"):
        failures += line(f"{name} 10-90 % rise", col(f"rate_{name}_rise"), "s", 0.15)
        failures += line(f"{name} overshoot", col(f"rate_{name}_over"), "%", 15.0, fmt="{:.1f}")
        line(f"{name} error 0.5 s after the step", col(f"rate_{name}_ss"), "%", fmt="{:.1f}")
    print("  H2 10 deg attitude step (the estimate the controller flies; truth alongside)")
    for name in ("roll", "pitch"):
        failures += line(f"{name} overshoot", col(f"att_{name}_over"), "%", 10.0, fmt="{:.1f}")
        failures += line(f"{name} 10-90 % rise", col(f"att_{name}_rise"), "s", 0.3)
        failures += line(f"{name} cross-axis excursion", col(f"att_{name}_cross"), "deg", 2.0, fmt="{:.2f}")
        failures += line(f"{name} overshoot, truth attitude", col(f"att_{name}_over_truth"), "%", 10.0, fmt="{:.1f}")
    print("  H8 20 m leg at 5 m/s (trapezoid, MPC_ACC_HOR), truth")
    failures += line("cross-track RMS", col("xtrack"), "m", 0.5)
    failures += line("distance from the end point 3 s after the leg", col("arrive"), "m", 2.0)
    print("  landing on the take-off pad, GPS-only guidance (<= 0.3 m needs a relative sensor)")
    line("touchdown error", col("land_err"), "m")
    touchdowns = sum(col("land_ok"))
    print(f"  {'touchdown detected':<44} {touchdowns}/{len(seeds)}   {verdict(touchdowns == len(seeds))}")
    failures += int(touchdowns != len(seeds))
    closed, alone, update_us = closed_loop_rtf(10.0 if quick else 20.0)
    print("  speed (one core, in-process; compare ratios, the machine is noisy)")
    print(f"  {'plant alone':<44} {alone:6.1f} x real time")
    print(f"  {'plant + sensors + estimator + controller':<44} {closed:6.1f} x real time "
          f"(closed loop / plant alone = {closed / alone:.2f})")
    print(f"  {'HeliController.update()':<44} {update_us:6.1f} us per call at 400 Hz "
          f"(in the hover runs {statistics.mean(col('update_us')):.1f} us); budget ~40 us")
    print(f"  ({len(seeds)} seeds flown in {wall:.0f} s wall; the whole stack's speed: the speed group)")
    return failures
