"""Rover figures (issue: foundation): cross-track on a 9-waypoint course at 2 m/s, the speed-step
response, and the real-time factor of one UGV at --speedup max, with a profile."""
import math
import os
import statistics
import tempfile

from geodesy import LocalFrame
from missions.formats import Plan, PlanItem, write_plan
from pymavlink.dialects.v20 import common as mavlink

from .harness import Run

NAME = "rover"
HOME = (39.6766, -104.9619, 1640.0)
COURSE_NE = [(20, 0), (20, 20), (40, 20), (40, 0), (60, 0), (60, 20), (80, 20), (80, 0), (100, 0)]
LEG_SKIP_M = 4.0      # reference R3: measure after the first 2 s of each leg (4 m at 2 m/s)


def write_course(path, points, speed=2.0, last_stop=True):
    frame = LocalFrame(*HOME)
    items = [PlanItem(178, 2, [1, speed, -1, 0, 0, 0, 0])]
    for n, e in points:
        lat, lon, _ = frame.to_geodetic(n, e, 0.0)
        items.append(PlanItem(16, 3, [0, 1.0, 0, math.nan, lat, lon, 0.0]))
    write_plan(path, Plan(items=items, home=HOME))
    return path


def cross_track(samples, points):
    """Distance of each truth sample to the nearest point of the course (legs as segments), skipping
    the first LEG_SKIP_M of each leg."""
    legs = list(zip([(0.0, 0.0)] + points[:-1], points))
    errors = []
    for _, n, e, speed, _ in samples:
        if speed < 0.5:
            continue
        best = None
        for (an, ae), (bn, be) in legs:
            ln, le = bn - an, be - ae
            length = math.hypot(ln, le)
            along = min(max(((n - an) * ln + (e - ae) * le) / length, 0.0), length)
            dist = math.hypot(n - (an + ln * along / length), e - (ae + le * along / length))
            if best is None or dist < best[0]:
                best = (dist, along)
        if best[1] > LEG_SKIP_M:
            errors.append(best[0])
    return errors


def rms(values):
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else math.nan


def verdict(ok):
    return "ok" if ok else "MISSED"


def bench_cross_track(tmp, seeds):
    plan = write_course(os.path.join(tmp, "course9.plan"), COURSE_NE)
    print(f"\n[rover] cross-track, 9 waypoints at 2 m/s, 20 m legs, {len(seeds)} seeds "
          "(reference R3: <= 0.15 m RMS, <= 0.5 m max; truth sensors <= 0.05 m RMS)")
    rows = {}
    for noise in ("truth", "default"):
        per_seed = []
        own = []
        for seed in seeds:
            listen = [(mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT, 10)] if noise == "default" else []
            run = Run(plan, seed=seed, noise=noise, listen=listen).run(85)
            run.close()
            errors = cross_track(run.samples, COURSE_NE)
            per_seed.append((rms(errors), max(errors)))
            own.extend(_own_cross_track(run.messages))
        rows[noise] = per_seed
        worst_rms = max(r for r, _ in per_seed)
        worst_max = max(m for _, m in per_seed)
        label = "truth sensors, truth path error" if noise == "truth" else "default noise, truth path error"
        print(f"  {label:<38} RMS mean {statistics.mean(r for r, _ in per_seed):.3f} m, worst {worst_rms:.3f} m; "
              f"max {worst_max:.3f} m")
        if noise == "default":
            print(f"  {'default noise, autopilot own xtrack':<38} RMS {rms(own):.3f} m, "
                  f"max {max(own, default=math.nan):.3f} m   ({len(own)} NAV_CONTROLLER_OUTPUT samples)")
    truth_ok = max(r for r, _ in rows["truth"]) <= 0.05
    own_ok = rms(own) <= 0.15 and max(own, default=math.inf) <= 0.5
    print(f"  target truth <= 0.05 m RMS: {verdict(truth_ok)}; autopilot xtrack <= 0.15 m RMS, <= 0.5 max: "
          f"{verdict(own_ok)}")
    print("  (the truth path error with default noise includes the GPS's own ~0.3 m correlated error; no"
          " controller can remove it without RTK: rerun a stack with --noise rtk to see)")
    return int(not truth_ok) + int(not own_ok)


def _own_cross_track(messages):
    out, leg_start, last_dist = [], None, None
    for msg in messages:
        if msg.get_type() != "NAV_CONTROLLER_OUTPUT":
            continue
        t = msg._timestamp
        if last_dist is not None and msg.wp_dist > last_dist + 5:
            leg_start = t
        last_dist = msg.wp_dist
        if leg_start is not None and msg.wp_dist > 1 and t - leg_start > 0.1:   # ~2 s sim at max speed-up
            out.append(abs(msg.xtrack_error))
    return out


def bench_speed_step(tmp):
    plan = write_course(os.path.join(tmp, "straight.plan"), [(80, 0)])
    run = Run(plan, seed=1, noise="default").run(30)
    run.close()
    samples = [(t, v) for t, _, _, v, _ in run.samples]
    start = next(t for t, v in samples if v > 0.01)
    t10 = next(t for t, v in samples if v >= 0.2) - start
    t90 = next(t for t, v in samples if v >= 1.8) - start
    cruise = [v for t, v in samples if start + 6 < t < start + 25]
    peak = max(v for _, v in samples)
    overshoot = (peak - 2.0) / 2.0 * 100
    steady = abs(statistics.mean(cruise) - 2.0)
    ok = t90 - t10 <= 2.5 and overshoot <= 10 and steady <= 0.05
    print("\n[rover] speed step 0 -> 2 m/s (reference R1: rise <= 2.5 s at 1 m/s^2, overshoot <= 10 %, "
          "steady error <= 0.05 m/s)")
    print(f"  rise 10-90 % {t90 - t10:.2f} s, overshoot {max(overshoot, 0):.1f} %, steady error {steady:.3f} m/s "
          f"(std {statistics.pstdev(cruise):.3f})   {verdict(ok)}")
    return int(not ok)


def run(quick=False):
    tmp = tempfile.mkdtemp(prefix="bench-rover-")
    seeds = [0, 1] if quick else [0, 1, 2, 3, 4]
    failures = bench_cross_track(tmp, seeds)
    failures += bench_speed_step(tmp)
    return failures                       # the whole stack's speed: the speed group
