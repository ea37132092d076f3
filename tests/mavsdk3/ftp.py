#!/usr/bin/env python3
"""MAVLink FTP with the ftp plugin: list the vehicle's root and /metadata, download the component metadata
(general.json, burst mode) and check it is JSON that names the parameter metadata; then create a directory,
upload a file into it, list it, download it back and compare, check the CRCs agree, and remove file and
directory again."""
import json
import os
import tempfile

from common import ScriptFailure, run, say  # first: it quiets mavsdk 3.17's rename warning
from mavsdk.ftp import FtpError


def names(entries):
    """Names of a listing's entries (mavsdk_server lists them as 'name' or 'name\\tsize')."""
    return [e.split("\t")[0] for e in entries]


async def transfer(stream, what):
    shown = -1
    async for progress in stream:
        if progress.total_bytes:
            percent = 100 * progress.bytes_transferred // progress.total_bytes
            if percent >= shown + 50:
                shown = percent
                say(f"  {what}: {progress.bytes_transferred}/{progress.total_bytes} bytes")


async def fly(drone, args):
    ftp = drone.ftp
    root = await ftp.list_directory("/")
    say(f"/ : dirs {names(root.dirs)}, files {names(root.files)}")
    if "metadata" not in names(root.dirs):
        raise ScriptFailure(f"no /metadata directory in the listing of /: {root.dirs}")
    meta = await ftp.list_directory("/metadata")
    say(f"/metadata : files {names(meta.files)}")
    if "general.json" not in names(meta.files):
        raise ScriptFailure(f"no general.json in /metadata: {meta.files}")

    with tempfile.TemporaryDirectory(prefix="mavsdk3-ftp-") as folder:
        down = os.path.join(folder, "down")
        os.mkdir(down)
        await transfer(ftp.download("/metadata/general.json", down, True), "download /metadata/general.json")
        with open(os.path.join(down, "general.json"), "rb") as f:
            raw = f.read()
        try:
            general = json.loads(raw)
        except ValueError as exc:
            raise ScriptFailure(f"general.json is not JSON ({exc}): {raw[:80]!r}") from None
        say(f"general.json: {len(raw)} bytes, keys {sorted(general)}")
        if "parameters.json" not in raw.decode("utf-8", "replace"):
            raise ScriptFailure(f"general.json does not name the parameter metadata file: {raw[:200]!r}")

        remote_dir = f"/mavsdk3-ftp-{os.getpid()}"
        content = bytes((i * 31 + 7) % 256 for i in range(3000))
        local = os.path.join(folder, "payload.bin")
        with open(local, "wb") as f:
            f.write(content)
        say(f"create_directory {remote_dir}")
        await ftp.create_directory(remote_dir)
        await transfer(ftp.upload(local, remote_dir), f"upload payload.bin to {remote_dir}")
        listing = await ftp.list_directory(remote_dir)
        say(f"{remote_dir} : files {listing.files}")
        if "payload.bin" not in names(listing.files):
            raise ScriptFailure(f"the uploaded file is not listed in {remote_dir}: {listing.files}")
        back = os.path.join(folder, "back")
        os.mkdir(back)
        await transfer(ftp.download(f"{remote_dir}/payload.bin", back, False), "download it back")
        with open(os.path.join(back, "payload.bin"), "rb") as f:
            returned = f.read()
        if returned != content:
            raise ScriptFailure(f"the file came back different: {len(returned)} bytes, {len(content)} sent")
        if not await ftp.are_files_identical(local, f"{remote_dir}/payload.bin"):
            raise ScriptFailure("are_files_identical() says the uploaded file differs from the local one")
        say("downloaded copy identical; CRCs agree")

    await ftp.remove_file(f"{remote_dir}/payload.bin")
    await ftp.remove_directory(remote_dir)
    root = await ftp.list_directory("/")
    if remote_dir.lstrip("/") in names(root.dirs):
        raise ScriptFailure(f"{remote_dir} is still listed after remove_directory: {root.dirs}")
    say(f"removed {remote_dir}/payload.bin and {remote_dir}")
    try:
        await ftp.list_directory(remote_dir)
    except FtpError as exc:
        say(f"listing the removed directory fails as it should: {exc._result.result}")
    else:
        raise ScriptFailure(f"{remote_dir} can still be listed after remove_directory")


if __name__ == "__main__":
    run(fly, __doc__, timeout_s=60.0)
