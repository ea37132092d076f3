"""MAV_CMD_PREFLIGHT_CALIBRATION as PX4 runs it (firmware_sim/calibration.py), on one rover stack:

- MAVSDK 4.x's calibration plugin, which follows PX4's "[cal] ..." STATUSTEXTs: gyro and level horizon
  complete on the still vehicle with rising progress; accelerometer and magnetometer fail as in PX4
  SITL, which cannot turn the vehicle over (after the side it stands on); a cancel is reported;
- pymavlink: refused while armed (TEMPORARILY_REJECTED, and why) with nothing else disturbed; while one
  runs, arming is refused and the pre-arm check unhealthy, a second calibration is denied, and a cancel
  ends it.
"""
import threading
import time

import pytest
from mavsdk.plugins.calibration import Calibration, CalibrationResult
from mavsdk.plugins.param import Param
from pymavlink import mavutil

from tests.conftest import start_stack
from tests.mavclient import Link, Recorder
from tests.mavsdk_driver import mavsdk_system, wait_until

M = mavutil.mavlink
CAL = M.MAV_CMD_PREFLIGHT_CALIBRATION
PREARM = M.MAV_SYS_STATUS_PREARM_CHECK


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    stack = start_stack(str(tmp_path_factory.mktemp("calibration")), speedup="16")
    yield stack
    stack.stop()


def calibrate(start, timeout):
    """Run one calibration through the plugin; its callbacks (result, has_progress, progress, text) up to the
    first result that is not NEXT."""
    events, over = [], threading.Event()

    def on_progress(result, data, _):
        events.append((result, data.has_progress, data.progress, data.status_text))
        if result != CalibrationResult.NEXT:
            over.set()
    start(on_progress)
    assert over.wait(timeout), f"no final result within {timeout} s: {events[-5:]}"
    return events


def progress_of(events):
    return [p for r, has, p, _ in events if r == CalibrationResult.NEXT and has]


@pytest.mark.timeout(90)
def test_mavsdk_calibrations_on_a_still_rover(stack):
    with mavsdk_system(stack, stack_log_chars=4000) as system:
        cal, param = Calibration(system), Param(system)
        wall = time.monotonic()
        events = calibrate(cal.calibrate_gyro_async, 20)
        progress = progress_of(events)
        assert events[-1][0] == CalibrationResult.SUCCESS, f"gyro: {events[-3:]}"
        assert progress[0] == 0.0 and progress == sorted(progress) and len(set(progress)) >= 10, \
            f"gyro progress does not rise in steps from 0: {progress}"
        assert progress[-1] == pytest.approx(1.0), f"gyro progress ended at {progress[-1]}"

        events = calibrate(cal.calibrate_level_horizon_async, 20)
        progress = progress_of(events)
        assert events[-1][0] == CalibrationResult.SUCCESS, f"level horizon: {events[-3:]}"
        assert progress == sorted(progress) and progress[-1] == pytest.approx(1.0), f"level progress {progress}"
        for name in ("SENS_BOARD_X_OFF", "SENS_BOARD_Y_OFF"):
            assert abs(param.get_param_float(name)) < 3.0, f"{name}: a parked rover is nearly level"
        print(f"gyro and level: {time.monotonic() - wall:.1f} s wall")

        # A cancel while the accelerometer waits for the vehicle to rest.
        cancelled, over = [], threading.Event()
        cal.calibrate_accelerometer_async(lambda r, d, _: (cancelled.append(r), r != CalibrationResult.NEXT
                                                           and over.set()))
        wait_until(lambda: cancelled, 5.0, lambda: "no callback after the accelerometer calibration started")
        cal.cancel()
        assert over.wait(5.0) and cancelled[-1] == CalibrationResult.CANCELLED, f"cancel: {cancelled}"

        # Accelerometer and magnetometer: the side the rover stands on, then PX4 SITL's failure.
        texts_on_wire = Recorder(stack.gcs_url(), sysid=stack.sysid())
        texts_on_wire.start()
        events = calibrate(cal.calibrate_accelerometer_async, 30)
        texts = [t for *_, t in events if t]
        assert events[-1][0] == CalibrationResult.FAILED, f"accel: {events[-3:]}"
        # PX4 says why ("timeout: no motion"), which ends the plugin's calibration, then "failed: accel": a
        # calibration started between the two would take that second text as its own failure.
        texts_on_wire.wait("STATUSTEXT", lambda m: "calibration failed: accel" in m.text, timeout=5.0, since=0)
        texts_on_wire.close()
        assert any("down orientation detected" in t for t in texts), f"accel instructions: {texts}"
        assert any(abs(p - 0.17) < 1e-6 for p in progress_of(events)), \
            f"the down side was not measured (17 %): {progress_of(events)}"
        events = calibrate(cal.calibrate_magnetometer_async, 30)
        texts = [t for *_, t in events if t]
        assert events[-1][0] == CalibrationResult.FAILED, f"mag: {events[-3:]}"
        assert any("Rotate vehicle" in t for t in texts), f"mag instructions: {texts}"
        print(f"all calibrations: {time.monotonic() - wall:.1f} s wall")


def _statustexts(link, mark):
    return [m.text for m in link.since(mark, "STATUSTEXT")]


@pytest.mark.timeout(60)
def test_refusals_while_armed_and_while_calibrating(stack):
    link = Link(stack.gcs_url())
    try:
        link.mav.param_request_read_send(*link.target, b"SYS_AUTOSTART", -1)    # a client speaks: streams
        link.wait_ready()
        assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        before = link.wait("HEARTBEAT")
        mark = link.mark()
        ack = link.command(CAL, 1)
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED, f"gyro calibration while armed: {ack}"
        link.wait("STATUSTEXT", lambda m: m.text == "Calibration denied: vehicle armed", since=mark)
        after = link.wait("HEARTBEAT", timeout=3.0)
        assert after.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, "the refused calibration disarmed the vehicle"
        assert after.custom_mode == before.custom_mode, "the refused calibration changed the mode"
        link.wait("GLOBAL_POSITION_INT", timeout=3.0)                     # the streams go on
        time.sleep(0.5)
        assert not any(t.startswith("[cal]") for t in _statustexts(link, mark)), _statustexts(link, mark)
        assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED

        # While a (magnetometer: long) calibration runs.
        mark = link.mark()
        assert link.command(CAL, 0, 1).result == M.MAV_RESULT_ACCEPTED
        link.wait("STATUSTEXT", lambda m: m.text == "[cal] calibration started: 2 mag", since=mark)
        link.wait("SYS_STATUS", lambda m: not m.onboard_control_sensors_health & PREARM, 3.0,
                  what="SYS_STATUS with the pre-arm check unhealthy while calibrating")
        ack = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)          # forced: still refused
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED, f"armed while calibrating: {ack}"
        link.wait("STATUSTEXT", lambda m: m.text == "Arming denied: calibrating", since=mark)
        assert link.command(CAL, 1).result == M.MAV_RESULT_DENIED, "a second calibration while one runs"
        link.wait("STATUSTEXT", lambda m: m.text == f"command denied during calibration: {CAL}", since=mark)
        assert link.command(CAL).result == M.MAV_RESULT_ACCEPTED, "cancel refused"
        link.wait("STATUSTEXT", lambda m: m.text == "[cal] calibration cancelled", since=mark)
        link.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM, 3.0,
                  what="SYS_STATUS with the pre-arm check healthy after the cancel")
        assert link.command(CAL).result == M.MAV_RESULT_ACCEPTED, "a cancel with nothing running is accepted"
        assert link.command(CAL, 0, 0, 1).result == M.MAV_RESULT_UNSUPPORTED, "barometer calibration"
        assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
    finally:
        link.close()
