#!/usr/bin/env python3
"""Sensor calibration on the ground, disarmed: calibrate_gyro() then calibrate_level_horizon(), each followed
to its end with its progress and status texts; both must finish with success, and telemetry's health must then
report the gyro and accelerometer calibrated and the vehicle armable. The level offsets it stores
(SENS_BOARD_X_OFF / _Y_OFF) are read back and must be small: the vehicle stands on level ground."""
import time

from common import ScriptFailure, first, run, say, wait_for_condition  # first: it quiets mavsdk 3.17's rename warning
from mavsdk.calibration import CalibrationError
from mavsdk.param import ParamError

CALIBRATION_S = 60.0              # wall seconds each calibration may take (PX4's gyro one takes a few seconds)
LEVEL_PARAMS = ("SENS_BOARD_X_OFF", "SENS_BOARD_Y_OFF")   # the level horizon: the board's roll and pitch [deg]
LEVEL_MAX_DEG = 5.0               # the vehicle stands on level ground: the offsets found must be small


async def calibrate(name, stream):
    say(f"{name}: starting")
    updates, last = 0, None
    try:
        async for progress in stream:
            updates += 1
            parts = []
            if progress.has_progress:
                last = progress.progress
                parts.append(f"{100 * progress.progress:3.0f} %")
            if progress.has_status_text:
                parts.append(repr(progress.status_text))
            say(f"  {name}: {' '.join(parts) or '(no detail)'}")
    except CalibrationError as exc:
        raise ScriptFailure(f"{name} failed: {exc._result.result} ({exc._result.result_str})") from None
    say(f"{name}: finished with success after {updates} update(s), last progress "
        f"{'none' if last is None else f'{100 * last:.0f} %'}")


async def level_offsets(drone, when):
    values = {}
    for name in LEVEL_PARAMS:
        try:
            values[name] = await drone.param.get_param_float(name)
        except ParamError as exc:
            raise ScriptFailure(f"{name} cannot be read {when} the level calibration: {exc._result.result}") from None
    say(f"{when}: " + ", ".join(f"{n} = {v:+.3f} deg" for n, v in values.items()))
    return values


async def fly(drone, args):
    await wait_for_condition(drone.telemetry.health(), lambda h: h.is_global_position_ok, 30.0,
                             lambda h: f"the estimator never got going: {h}")
    if await first(drone.telemetry.armed()):
        raise ScriptFailure("the vehicle is armed: calibrations are done disarmed on the ground")
    await level_offsets(drone, "before")
    await calibrate("gyro calibration", drone.calibration.calibrate_gyro())
    await calibrate("level horizon calibration", drone.calibration.calibrate_level_horizon())
    after = await level_offsets(drone, "after")
    if any(abs(v) > LEVEL_MAX_DEG for v in after.values()):
        raise ScriptFailure(f"the level calibration found a tilt over {LEVEL_MAX_DEG:g} deg on level ground: {after}")
    # The vehicle is not armable while a calibration runs; it must be again soon after, calibrated.
    done = time.monotonic()
    health = await wait_for_condition(
        drone.telemetry.health(),
        lambda h: h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok and h.is_armable, 10.0,
        lambda h: f"after the calibrations the health says: gyro calibrated {h.is_gyrometer_calibration_ok}, "
                  f"accelerometer calibrated {h.is_accelerometer_calibration_ok}, armable {h.is_armable}")
    say(f"health {time.monotonic() - done:.1f} s after: gyro calibrated {health.is_gyrometer_calibration_ok}, "
        f"accelerometer calibrated {health.is_accelerometer_calibration_ok}, armable {health.is_armable}")

if __name__ == "__main__":
    run(fly, __doc__, timeout_s=2 * CALIBRATION_S + 30.0)
