#!/usr/bin/env python3
"""List the vehicle's onboard logs, download the newest into a temporary directory with progress, and check
that the file has the entry's size and starts with the ULog magic. A vehicle with no log yet gets one: the
script arms it for two seconds on the ground (a log runs from arming to disarming)."""
import asyncio
import os
import tempfile

from common import ScriptFailure, run, say, wait_for_condition, wait_ready_to_fly  # first: quiets a warning
from mavsdk.log_files import LogFilesError, LogFilesResult

ULOG_MAGIC = b"ULog\x01\x12\x35"      # the 7 bytes every ULog starts with (a version byte follows)


async def entries(drone):
    try:
        return await drone.log_files.get_entries()
    except LogFilesError as exc:
        if exc._result.result == LogFilesResult.Result.NO_LOGFILES:
            return []
        raise


async def fly(drone, args):
    found = await entries(drone)
    say(f"{len(found)} log(s) on the vehicle")
    if not found:
        await wait_ready_to_fly(drone)
        say("no log yet: arming for 2 s on the ground to make one")
        await drone.action.arm()
        await asyncio.sleep(2.0)
        await drone.action.disarm()
        await wait_for_condition(drone.telemetry.armed(), lambda armed: not armed, 10.0,
                                 lambda armed: "still armed after disarm()")
        await asyncio.sleep(1.0)                  # the log is closed at disarming
        found = await entries(drone)
        say(f"{len(found)} log(s) on the vehicle")
        if not found:
            raise ScriptFailure("arming and disarming made no log")
    for entry in found:
        say(f"  log {entry.id}: {entry.date}, {entry.size_bytes} bytes")
    newest = max(found, key=lambda e: (e.date, e.id))
    if newest.size_bytes <= len(ULOG_MAGIC):
        raise ScriptFailure(f"the newest log (id {newest.id}) has {newest.size_bytes} bytes")

    with tempfile.TemporaryDirectory(prefix="mavsdk3-logs-") as folder:
        path = os.path.join(folder, f"log-{newest.id}.ulg")
        say(f"downloading log {newest.id} to {path}")
        shown = -1
        async for progress in drone.log_files.download_log_file(newest, path):
            percent = int(progress.progress * 100)
            if percent >= shown + 25:
                shown = percent
                say(f"  {percent:3d} %")
        if not os.path.exists(path):
            raise ScriptFailure(f"the download ended but {path} does not exist")
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(16)
    say(f"downloaded {size} bytes; first bytes {head[:8]!r}")
    if size != newest.size_bytes:
        raise ScriptFailure(f"downloaded {size} bytes, the log entry says {newest.size_bytes}")
    if not head.startswith(ULOG_MAGIC):
        raise ScriptFailure(f"the download does not start with the ULog magic {ULOG_MAGIC!r}: {head[:8]!r}")


if __name__ == "__main__":
    run(fly, __doc__, timeout_s=60.0)
