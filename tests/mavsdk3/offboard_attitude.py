#!/usr/bin/env python3
"""Offboard attitude control: take off, start offboard with a level attitude at hover thrust (MPC_THR_HOVER),
roll right, pitch forward (set_attitude), then turn with a body yaw rate (set_attitude_rate); each step is checked
against the attitude in telemetry, and the height must stay sane throughout. Then stop offboard and land."""
import asyncio

from common import (ScriptFailure, Watch, run, say, take_off_to, wait_landed_and_disarmed,
                    wait_ready_to_fly)  # first: it quiets mavsdk 3.17's rename warning
from mavsdk.offboard import Attitude, AttitudeRate, OffboardError
from mavsdk.param import ParamError

ALTITUDE_M = 10.0
TILT_DEG = 10.0
ANGLE_TOLERANCE_DEG = 3.0
YAW_RATE_DEG_S = 30.0
SETTLE_S = 10.0                     # wall seconds for an attitude step to show
HOLD_S = 0.3                        # and how long it must then hold (a tilt accelerates: keep it short)
MIN_HEIGHT_M, MAX_HEIGHT_M = 4.0, 25.0


def wrap_deg(angle):
    return (angle + 180.0) % 360.0 - 180.0


async def fly(drone, args):
    await wait_ready_to_fly(drone)
    try:
        hover = await drone.param.get_param_float("MPC_THR_HOVER")
    except ParamError as exc:
        hover = 0.5
        say(f"MPC_THR_HOVER not readable ({exc._result.result}): hover thrust taken as {hover:g}")
    say(f"hover thrust {hover:.3f}")
    await take_off_to(drone, ALTITUDE_M)
    watch = Watch(drone, "position", "attitude_euler", "flight_mode")
    await watch.ready()

    def describe():
        a = watch.attitude_euler
        return (f"roll {a.roll_deg:+.1f} pitch {a.pitch_deg:+.1f} yaw {a.yaw_deg:+.1f} deg, "
                f"{watch.position.relative_altitude_m:.1f} m above home, mode {watch.flight_mode}")

    def height_ok():
        h = watch.position.relative_altitude_m
        if not MIN_HEIGHT_M < h < MAX_HEIGHT_M:
            raise ScriptFailure(f"height left {MIN_HEIGHT_M:g}..{MAX_HEIGHT_M:g} m under attitude control: "
                                f"{describe()}")
        return True

    heading = watch.attitude_euler.yaw_deg
    await drone.offboard.set_attitude(Attitude(0.0, 0.0, heading, hover))
    say("starting offboard with a level attitude at hover thrust")
    try:
        await drone.offboard.start()
    except OffboardError as exc:
        raise ScriptFailure(f"offboard.start() refused: {exc._result.result} ({exc._result.result_str}) after a "
                            f"set_attitude setpoint; {describe()}") from None
    await watch.until(lambda: str(watch.flight_mode) == "OFFBOARD", 5.0,
                      lambda: f"offboard.start() returned but the mode is {watch.flight_mode}")
    say(f"in OFFBOARD: {describe()}")

    async def attitude_step(name, roll, pitch):
        say(f"{name}: set_attitude(roll {roll:+g}, pitch {pitch:+g}, yaw {heading:.0f}, thrust {hover:.2f})")
        await drone.offboard.set_attitude(Attitude(roll, pitch, heading, hover))

        def reached():
            a = watch.attitude_euler
            return height_ok() and abs(a.roll_deg - roll) < ANGLE_TOLERANCE_DEG and \
                abs(a.pitch_deg - pitch) < ANGLE_TOLERANCE_DEG and abs(wrap_deg(a.yaw_deg - heading)) < 10.0
        await watch.until(reached, SETTLE_S, lambda: f"{name}: attitude not reached: {describe()}")
        say(f"  reached: {describe()}")
        await asyncio.sleep(HOLD_S)
        if not reached():
            raise ScriptFailure(f"{name}: the attitude did not hold for {HOLD_S:g} s: {describe()}")
        say(f"  held {HOLD_S:g} s: {describe()}")

    await attitude_step("roll right", TILT_DEG, 0.0)
    await attitude_step("level", 0.0, 0.0)
    await attitude_step("pitch forward (nose down)", 0.0, -TILT_DEG)
    await attitude_step("level", 0.0, 0.0)

    say(f"set_attitude_rate: yaw {YAW_RATE_DEG_S:+g} deg/s, level, thrust {hover:.2f}")
    start_yaw = watch.attitude_euler.yaw_deg
    await drone.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, YAW_RATE_DEG_S, hover))
    await watch.until(lambda: height_ok() and wrap_deg(watch.attitude_euler.yaw_deg - start_yaw) > 60.0, SETTLE_S * 2,
                      lambda: f"yaw rate {YAW_RATE_DEG_S:g} deg/s: turned only "
                              f"{wrap_deg(watch.attitude_euler.yaw_deg - start_yaw):+.0f} deg; {describe()}")
    a = watch.attitude_euler
    say(f"  turned {wrap_deg(a.yaw_deg - start_yaw):+.0f} deg: {describe()}")
    if abs(a.roll_deg) > 2 * ANGLE_TOLERANCE_DEG or abs(a.pitch_deg) > 2 * ANGLE_TOLERANCE_DEG:
        raise ScriptFailure(f"a pure yaw rate tilted the vehicle: {describe()}")
    heading = a.yaw_deg
    await drone.offboard.set_attitude(Attitude(0.0, 0.0, heading, hover))
    await asyncio.sleep(0.3)

    say("stopping offboard")
    await drone.offboard.stop()
    await watch.until(lambda: str(watch.flight_mode) != "OFFBOARD", 5.0,
                      lambda: f"still {watch.flight_mode} after offboard.stop()")
    await asyncio.sleep(1.0)
    say(f"mode {watch.flight_mode}: {describe()}; landing")
    watch.close()
    await drone.action.land()
    await wait_landed_and_disarmed(drone)


if __name__ == "__main__":
    run(fly, __doc__, timeout_s=120.0)
