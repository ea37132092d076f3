"""Onboard flight logs (ULog, one per flight from arming to disarming) and the MAVLink log
microservice, with a live helicopter at --speedup max: MAVSDK's log_files plugin lists and downloads
them, pyulog reads the download as it reads a PX4 log, pymavlink asks the raw questions (a whole log
in one LOG_REQUEST_DATA, an unknown id, an offset past the end), and LOG_ERASE empties the list."""
import os
import threading

import pytest
from mavsdk.plugins.log_files import LogFiles, LogFilesError, LogFilesResult
from pymavlink import mavutil
from pyulog import ULog

from tests.mavsdk_driver import mavsdk_system
from tests.test_failsafes import AUTO, SUB_LAND, _hover, _set_param, _up

M = mavutil.mavlink
HOVER_ALT_M = 6.0
ARMED, DISARMED = 2, 1                 # PX4's vehicle_status.arming_state
NAV_STATE_AUTO_LAND = 18
TOPICS = {"vehicle_attitude", "vehicle_angular_velocity", "vehicle_local_position", "vehicle_global_position",
          "vehicle_gps_position", "battery_status", "vehicle_status", "actuator_outputs",
          "vehicle_local_position_setpoint"}


def _fly_and_land(gcs):
    """Take off to HOVER_ALT_M, change a parameter in flight, land, until the vehicle disarmed."""
    _hover(gcs, HOVER_ALT_M)
    _set_param(gcs, "MPC_XY_CRUISE", 4.0)
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, AUTO, SUB_LAND).result == M.MAV_RESULT_ACCEPTED
    disarmed = gcs.recv("HEARTBEAT", 60, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert disarmed is not None, "the helicopter did not land and disarm"


def _entries(log_files):
    try:
        return log_files.get_entries()
    except LogFilesError as exc:
        if exc.result == LogFilesResult.NO_LOGFILES:
            return []
        raise


def _download(log_files, entry, path):
    """MAVSDK's download; returns the progress values it reported."""
    done, progress, results = threading.Event(), [], []

    def on_progress(result, data, _):
        progress.append(data.progress)
        if result != LogFilesResult.NEXT:
            results.append(result)
            done.set()
    log_files.download_log_file_async(entry, path, on_progress)
    assert done.wait(30), f"download not finished; progress {progress[-3:]}"
    assert results == [LogFilesResult.SUCCESS], f"download ended with {results}"
    return progress


def _raw_log_data(gcs, log_id, ofs, count, size=None):
    """LOG_REQUEST_DATA from the GCS link; the LOG_DATA by offset, until a short (or empty) one or
    the log's `size`."""
    gcs.drain()
    gcs.mav.log_request_data_send(*gcs.target, log_id, ofs, count)
    chunks = {}
    while True:
        msg = gcs.recv("LOG_DATA", 5)
        assert msg is not None, f"LOG_DATA stopped after {len(chunks)} chunks"
        chunks[msg.ofs] = bytes(msg.data[:msg.count])
        if msg.count < 90 or (size is not None and msg.ofs + msg.count >= size):
            return chunks


def _check_flight_log(path, started_s):
    """The log pyulog reads: PX4's topics, the flight in them, the parameters, the texts."""
    log = ULog(path)
    assert TOPICS <= {d.name for d in log.data_list}
    for d in log.data_list:
        stamps = d.data["timestamp"]
        assert len(stamps) > 0 and all(a <= b for a, b in zip(stamps, stamps[1:])), d.name
        assert stamps[0] >= started_s * 1e6 - 1, f"{d.name} starts before the arming"
    status = log.get_dataset("vehicle_status").data
    assert status["arming_state"][0] == ARMED and status["arming_state"][-1] == DISARMED
    assert NAV_STATE_AUTO_LAND in set(status["nav_state"])
    local = log.get_dataset("vehicle_local_position").data
    climb_m = -min(local["z"]) + local["z"][0]
    assert HOVER_ALT_M - 1.0 < climb_m < HOVER_ALT_M + 1.5, f"climbed {climb_m:.1f} m, commanded {HOVER_ALT_M}"
    assert abs(local["z"][-1] - local["z"][0]) < 0.5, "the log does not end on the ground"
    q = log.get_dataset("vehicle_attitude").data
    norms = (q["q[0]"] ** 2 + q["q[1]"] ** 2 + q["q[2]"] ** 2 + q["q[3]"] ** 2) ** 0.5
    assert abs(norms - 1.0).max() < 1e-3
    assert log.initial_parameters["SDLOG_MODE"] == 0 and log.initial_parameters["MPC_XY_CRUISE"] == 5.0
    assert [(name, value) for _, name, value in log.changed_parameters] == [("MPC_XY_CRUISE", 4.0)]
    texts = [m.message for m in log.logged_messages]
    assert "Armed" in texts and any("landed" in t for t in texts), texts
    assert log.msg_info_dict["sys_name"] == "PX4"


def test_each_flight_is_a_ulog_that_mavsdk_downloads_and_pyulog_reads(tmp_path):
    stack, gcs = _up(tmp_path, "heli")
    logs_dir = os.path.join(str(tmp_path), "params", f"heli-{stack.sysid()}.json.logs")
    try:
        with mavsdk_system(stack) as system:
            log_files = LogFiles(system)
            # No log yet: an answer (num_logs 0), not a timeout.
            with pytest.raises(LogFilesError) as refused:
                log_files.get_entries()
            assert refused.value.result == LogFilesResult.NO_LOGFILES

            started_s = gcs.recv("ATTITUDE", 3).time_boot_ms / 1000.0
            _fly_and_land(gcs)
            entries = _entries(log_files)
            assert [e.id for e in entries] == [0]
            onboard = os.path.join(logs_dir, "1.ulg")
            assert entries[0].size_bytes == os.path.getsize(onboard) > 10_000
            downloaded = os.path.join(str(tmp_path), "flight1.ulg")
            progress = _download(log_files, entries[0], downloaded)
            assert progress[-1] == pytest.approx(1.0) and progress == sorted(progress)
            with open(downloaded, "rb") as a, open(onboard, "rb") as b:
                assert a.read() == b.read(), "the download differs from the onboard log"
            _check_flight_log(downloaded, started_s)

            # The rest of a log in one request (count 0xFFFFFFFF: the last 100 chunks, few enough for
            # pymavlink's socket), an offset past its end, an unknown id.
            size = entries[0].size_bytes
            tail_ofs = (size // 90 - 99) * 90
            chunks = _raw_log_data(gcs, 0, tail_ofs, 0xFFFFFFFF, size)
            assert sorted(chunks) == list(range(tail_ofs, size, 90))
            with open(onboard, "rb") as f:
                assert b"".join(chunks[ofs] for ofs in sorted(chunks)) == f.read()[tail_ofs:]
            assert _raw_log_data(gcs, 0, size + 900, 90) == {size + 900: b""}
            assert _raw_log_data(gcs, 7, 0, 90) == {0: b""}

            # A second flight, a second log (arming on the ground and disarming is a flight to PX4).
            assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
            assert gcs.recv("HEARTBEAT", 5, lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) is not None
            assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
            entries = _entries(log_files)
            assert [e.id for e in entries] == [0, 1] and entries[0].size_bytes == size
            second = ULog(os.path.join(logs_dir, "2.ulg"))
            assert list(second.get_dataset("vehicle_status").data["arming_state"])[-1] == DISARMED

            log_files.erase_all_log_files()
            assert _entries(log_files) == []
            assert os.listdir(logs_dir) == []
    finally:
        gcs.close()
        stack.stop()


def test_logging_off_writes_no_log(tmp_path):
    """SDLOG_MODE -1 (PX4's 'disabled'): a flight leaves no log, and the list says so."""
    stack, gcs = _up(tmp_path, "heli")
    try:
        _set_param(gcs, "SDLOG_MODE", -1)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
        gcs.drain()
        gcs.mav.log_request_list_send(*gcs.target, 0, 0xFFFF)
        entry = gcs.recv("LOG_ENTRY", 5)
        assert entry is not None and entry.num_logs == 0
    finally:
        gcs.close()
        stack.stop()
    assert not os.path.exists(os.path.join(str(tmp_path), "params", f"heli-{stack.sysid()}.json.logs"))
