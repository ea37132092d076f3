"""MAVLink FTP and component metadata against a live rover autopilot, with the real clients.

- MAVSDK 4.x's ftp plugin: create a directory, upload, list, download (burst), compare CRCs (equal
  and different), rename, remove file and directory; the files land in the vehicle's sandbox;
- COMPONENT_METADATA (and COMPONENT_INFORMATION) requested with pymavlink; the general and parameter
  metadata files fetched over FTP by MAVSDK match their CRCs and our parameter tables; MAVSDK's own
  component_metadata plugin gets the same parameter JSON;
- MAVProxy's `ftp list` / `ftp get` of the metadata, and its parameter fetch ends with every parameter;
- raw FTP frames: `..`, absolute paths, symlinks planted in the sandbox, writes to the metadata,
  malformed payloads are NAKed with the error the spec names; a repeated request is answered, not
  redone; sessions a vanished client left open are reclaimed.
"""
import json
import os
import struct
import threading
import time

import pytest
from mavsdk.plugins.component_metadata import ComponentMetadata, MetadataType
from mavsdk.plugins.ftp import Ftp, FtpError, FtpResult
from pymavlink.dialects.v20 import common

from firmware_sim import ftp as F
from firmware_sim.component_metadata import MESSAGES, METADATA_DIR
from firmware_sim.params import INT32
from firmware_sim.rover import PARAMS as ROVER_PARAMS
from tests.conftest import start_stack
from tests.mavclient import Client, mavutil
from tests.mavproxy_driver import MavProxy
from tests.mavsdk_driver import mavsdk_system, wait_until

M = mavutil.mavlink
DEFS = {d.name: d for d in ROVER_PARAMS}


@pytest.fixture(scope="module", autouse=True)
def metadata_messages():
    """pymavlink's common dialect (Client's) lacks COMPONENT_METADATA/_INFORMATION: known while this
    module runs, and only then (other modules, the fuzzer's dialect among them, see common as it is)."""
    common.mavlink_map.update(MESSAGES)
    yield
    for msg_id in MESSAGES:
        common.mavlink_map.pop(msg_id, None)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    os.environ["XDG_CACHE_HOME"] = str(tmp_path_factory.mktemp("cache"))   # MAVSDK's metadata cache
    stack = start_stack(tmp_path_factory.mktemp("ftp"))
    stack.sandbox = os.path.join(os.path.dirname(stack.log_path), "params", f"rover-{stack.sysid()}.json.ftp")
    yield stack
    stack.stop()


def reference_crc32(data):
    """CRC-32 bit by bit (reflected 0xEDB88320, from 0, no final inversion): PX4's and MAVSDK's."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def mavsdk_transfer(start, timeout=20.0):
    """Run an async MAVSDK ftp call (download/upload) to its end; its final FtpResult."""
    done, result = threading.Event(), []

    def on_progress(res, progress, _):
        if res != FtpResult.NEXT:
            result.append(res)
            done.set()
    start(on_progress)
    assert done.wait(timeout), "MAVSDK transfer never finished"
    return result[0]


def mftp_path(uri):
    prefix = "mftp://[;comp=1]"
    assert uri.startswith(prefix), f"uri {uri!r} is not an mftp URI on component 1"
    return uri[len(prefix):]


# --- MAVSDK ---------------------------------------------------------------------------------------

@pytest.mark.timeout(60)
def test_mavsdk_ftp_round_trip(stack, tmp_path):
    content = bytes((i * 7 + i // 251) & 0xFF for i in range(5000))     # 21 chunks, not a multiple of 239
    local = tmp_path / "upload" / "blob.bin"
    local.parent.mkdir()
    local.write_bytes(content)
    with mavsdk_system(stack) as system:
        ftp = Ftp(system)
        ftp.create_directory("/work")
        with pytest.raises(FtpError) as again:
            ftp.create_directory("/work")
        assert again.value.result == FtpResult.FILE_EXISTS, again.value
        assert mavsdk_transfer(lambda cb: ftp.upload_async(str(local), "/work", cb)) == FtpResult.SUCCESS
        assert (open(os.path.join(stack.sandbox, "work", "blob.bin"), "rb").read() == content), \
            "the uploaded file in the sandbox differs from what was sent"

        listing = {e.name: e for e in ftp.list_directory("/work").entries}
        assert "blob.bin" in listing, f"listing of /work: {list(listing)}"
        assert listing["blob.bin"].size_bytes in (0, len(content))    # size shown when the client parses it
        root = {e.name for e in ftp.list_directory("/").entries}
        assert {"work", METADATA_DIR} <= root, f"listing of /: {root}"

        down = tmp_path / "down"
        down.mkdir()                           # MAVSDK's burst download does not create it
        assert mavsdk_transfer(lambda cb: ftp.download_async("/work/blob.bin", str(down), True, cb)) \
            == FtpResult.SUCCESS
        assert (down / "blob.bin").read_bytes() == content, "burst download differs from the file"
        plain = tmp_path / "plain"
        assert mavsdk_transfer(lambda cb: ftp.download_async("/work/blob.bin", str(plain), False, cb)) \
            == FtpResult.SUCCESS
        assert (plain / "blob.bin").read_bytes() == content, "ReadFile download differs from the file"

        assert ftp.are_files_identical(str(local), "/work/blob.bin") is True
        changed = tmp_path / "changed.bin"
        changed.write_bytes(content[:-1] + b"\x00")
        assert ftp.are_files_identical(str(changed), "/work/blob.bin") is False

        ftp.rename("/work/blob.bin", "/work/renamed.bin")
        names = {e.name for e in ftp.list_directory("/work").entries}
        assert names == {"renamed.bin"}, f"after rename: {names}"
        with pytest.raises(FtpError):
            ftp.remove_directory("/work")              # not empty
        ftp.remove_file("/work/renamed.bin")
        ftp.remove_directory("/work")
        assert not os.path.exists(os.path.join(stack.sandbox, "work"))
        with pytest.raises(FtpError) as protected:
            ftp.remove_file("/metadata/general.json")      # the metadata is read-only
        assert protected.value.result == FtpResult.FILE_PROTECTED, protected.value
        assert os.path.exists(os.path.join(stack.sandbox, METADATA_DIR, "general.json"))


# --- COMPONENT_METADATA ---------------------------------------------------------------------------

def request_metadata(gcs, msg_id, kind):
    gcs.drain()
    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, msg_id)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, f"REQUEST_MESSAGE({msg_id}): {ack}"
    msg = gcs.recv(kind, 3)
    assert msg is not None, f"no {kind} after the accepted request"
    return msg


def download(ftp, remote, local_dir):
    local_dir.mkdir()
    assert mavsdk_transfer(lambda cb: ftp.download_async(remote, str(local_dir), True, cb)) == FtpResult.SUCCESS
    return (local_dir / os.path.basename(remote)).read_bytes()


def check_parameter_entries(document):
    entries = {e["name"]: e for e in document["parameters"]}
    assert set(entries) == set(DEFS), f"metadata names differ from the table: {set(entries) ^ set(DEFS)}"
    cruise = entries["MPC_XY_CRUISE"]
    d = DEFS["MPC_XY_CRUISE"]
    assert (cruise["type"], cruise["units"], cruise["default"], cruise["min"], cruise["max"]) == \
        ("Float", "m/s", d.default, d.min, d.max), cruise
    assert cruise["shortDesc"] and d.doc == cruise["longDesc"]
    action = entries["GF_ACTION"]
    assert action["type"] == "Int32" and DEFS["GF_ACTION"].kind == INT32
    assert [(v["value"], v["description"]) for v in action["values"]] == \
        [(0, "none"), (1, "warning"), (2, "hold"), (3, "return"), (4, "terminate (motors off)"), (5, "land")]
    assert entries["SYS_FAILURE_EN"]["values"] == [{"value": 0, "description": "Disabled"},
                                                   {"value": 1, "description": "Enabled"}]
    assert entries["COM_OF_LOSS_T"]["units"] == "s" and "units" not in entries["UGV_REVERSIBLE"]


@pytest.mark.timeout(60)
def test_component_metadata_files_over_ftp(stack, tmp_path):
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        meta = request_metadata(gcs, 397, "COMPONENT_METADATA")
        info = request_metadata(gcs, 395, "COMPONENT_INFORMATION")
    finally:
        gcs.close()
    assert (info.general_metadata_uri, info.general_metadata_file_crc) == (meta.uri, meta.file_crc)

    with mavsdk_system(stack) as system:
        ftp = Ftp(system)
        general_bytes = download(ftp, mftp_path(meta.uri), tmp_path / "g")
        assert reference_crc32(general_bytes) == meta.file_crc, "COMPONENT_METADATA.file_crc is not the file's"
        general = json.loads(general_bytes)
        assert general["version"] == 1
        (param_type,) = [t for t in general["metadataTypes"] if t["type"] == 1]     # COMP_METADATA_TYPE_PARAMETER
        param_bytes = download(ftp, mftp_path(param_type["uri"]), tmp_path / "p")
        assert reference_crc32(param_bytes) == param_type["fileCrc"], "the parameter file's CRC is not the listed one"
        document = json.loads(param_bytes)
        check_parameter_entries(document)

        # MAVSDK's component_metadata plugin does the whole flow itself (REQUEST_MESSAGE 397, FTP).
        plugin = ComponentMetadata(system)
        plugin.request_autopilot_component()
        got = {}

        def fetched():
            try:
                got["json"] = plugin.get_metadata(1, MetadataType.PARAMETER).json_metadata
            except Exception as exc:         # noqa: BLE001  (NotAvailable until the download ends)
                got["error"] = exc
            return bool(got.get("json"))
        wait_until(fetched, 20, lambda: f"MAVSDK component_metadata: {got.get('error')}")
        assert json.loads(got["json"]) == document


# --- MAVProxy -------------------------------------------------------------------------------------

@pytest.mark.timeout(60)
def test_mavproxy_ftp_list_get_and_param_fetch(stack, tmp_path):
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        gcs.mav.param_request_read_send(stack.sysid(), 1, b"MPC_XY_CRUISE", -1)
        count = gcs.recv("PARAM_VALUE", 3).param_count
    finally:
        gcs.close()
    mp = MavProxy(stack.tcp_url(), tmp_path)
    try:
        mp.expect(r"Detected vehicle", 20)
        m = mp.expect(r"Received (\d+) parameters", 30, what="Received N parameters")
        assert int(m.group(1)) == count, f"MAVProxy got {m.group(1)} of {count} parameters"
        mark = mp.mark()
        mp.send(f"ftp list /{METADATA_DIR}")
        size = os.path.getsize(os.path.join(stack.sandbox, METADATA_DIR, "parameters.json"))
        mp.expect(rf"parameters\.json\s+{size}\b", 15, mark, "parameters.json with its size")
        mp.expect(r"Total size", 15, mark)
        mark = mp.mark()
        local = tmp_path / "general_copy.json"
        mp.send(f"ftp get /{METADATA_DIR}/general.json {local}")
        expected = open(os.path.join(stack.sandbox, METADATA_DIR, "general.json"), "rb").read()
        m = mp.expect(r"Wrote (\d+) bytes", 15, mark, "the download's end")
        assert int(m.group(1)) == len(expected), m.group(0)
        # MAVProxy says so before it closes the file.
        wait_until(lambda: local.exists() and local.stat().st_size == len(expected), 5,
                   lambda: f"{local} not written whole")
        assert local.read_bytes() == expected
    finally:
        mp.close()


# --- raw frames -----------------------------------------------------------------------------------

class RawFtp:
    """FILE_TRANSFER_PROTOCOL requests as bytes, and the reply to each (by seq and req_opcode)."""

    def __init__(self, gcs, sysid):
        self.gcs, self.sysid, self.seq = gcs, sysid, 100

    def send(self, opcode, data=b"", session=0, offset=0, size=None, seq=None):
        self.seq = self.seq + 2 if seq is None else seq
        header = F.HEADER.pack(self.seq, session, opcode, len(data) if size is None else size, 0, 0, offset)
        payload = (header + data)[:251].ljust(251, b"\0")
        self.gcs.mav.file_transfer_protocol_send(0, self.sysid, 1, list(payload))
        return self.seq

    def reply(self, seq, opcode):
        msg = self.gcs.recv("FILE_TRANSFER_PROTOCOL", 3,
                            lambda m: struct.unpack_from("<H", bytes(m.payload))[0] == (seq + 1) & 0xFFFF
                            and m.payload[5] == opcode)
        assert msg is not None, f"no reply to FTP opcode {opcode} (seq {seq})"
        payload = bytes(msg.payload)
        _, session, code, size, _, burst, offset = F.HEADER.unpack_from(payload)
        return code, payload[12:12 + size], session

    def ask(self, opcode, data=b"", **kw):
        return self.reply(self.send(opcode, data, **kw), opcode)

    def nak(self, opcode, data=b"", **kw):
        code, body, _ = self.ask(opcode, data, **kw)
        assert code == F.NAK, f"opcode {opcode} {data[:40]!r}: ACK {body!r}, expected a NAK"
        return body[0]


@pytest.mark.timeout(60)
def test_sandbox_escapes_malformed_payloads_retries_and_sessions(stack):
    os.symlink("/etc", os.path.join(stack.sandbox, "outside"))
    os.symlink("/etc/passwd", os.path.join(stack.sandbox, "pw"))
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        ftp = RawFtp(gcs, stack.sysid())
        # Escapes: `..` and links are FileProtected; absolute paths stay inside (FileNotFound).
        for name in (b"../../../../etc/passwd\0", b"/metadata/../../x\0", b"outside/passwd\0", b"pw\0"):
            assert ftp.nak(F.OPEN_FILE_RO, name) == F.FILE_PROTECTED, name
        assert ftp.nak(F.LIST_DIRECTORY, b"/outside\0") == F.FILE_PROTECTED
        assert ftp.nak(F.CALC_FILE_CRC32, b"/pw\0") == F.FILE_PROTECTED
        assert ftp.nak(F.OPEN_FILE_RO, b"/etc/passwd\0") == F.FILE_NOT_FOUND
        assert ftp.nak(F.CREATE_FILE, b"outside/evil\0") == F.FILE_PROTECTED
        assert not os.path.exists("/etc/evil")
        code, listing, _ = ftp.ask(F.LIST_DIRECTORY, b"/\0")
        entries = listing.split(b"\0")
        assert code == F.ACK and b"D" + METADATA_DIR.encode() in entries and entries.count(b"S") == 2, listing
        assert ftp.nak(F.REMOVE_FILE, b"/metadata/general.json\0") == F.FILE_PROTECTED
        assert ftp.nak(F.CREATE_FILE, b"metadata/x.json\0") == F.FILE_PROTECTED
        assert ftp.nak(F.RENAME, b"metadata/general.json\0g.json\0") == F.FILE_PROTECTED

        # Malformed: sizes, names without an end, unknown opcodes, unopened sessions, reads past the end.
        assert ftp.nak(F.OPEN_FILE_RO, b"/metadata/general.json\0", size=240) == F.INVALID_DATA_SIZE
        assert ftp.nak(F.LIST_DIRECTORY, b"a" * 239) == F.INVALID_DATA_SIZE
        assert ftp.nak(F.OPEN_FILE_RO, b"") == F.INVALID_DATA_SIZE            # truncated: no name
        assert ftp.nak(77) == F.UNKNOWN_COMMAND
        assert ftp.nak(F.ACK) == F.UNKNOWN_COMMAND
        assert ftp.nak(F.READ_FILE, session=200, size=10) == F.INVALID_SESSION
        code, body, session = ftp.ask(F.OPEN_FILE_RO, b"/metadata/general.json\0", session=7)
        assert code == F.ACK and session == 7
        size = struct.unpack("<I", body)[0]
        assert ftp.nak(F.READ_FILE, session=7, offset=size, size=10) == F.EOF
        assert ftp.nak(F.BURST_READ_FILE, session=7, offset=size + 1000, size=239) == F.EOF
        assert ftp.ask(F.TERMINATE_SESSION, session=7)[0] == F.ACK

        # A repeated request (its ACK lost) gets the same reply; the next one is done.
        seq = ftp.send(F.CREATE_DIRECTORY, b"retry\0")
        assert ftp.reply(seq, F.CREATE_DIRECTORY)[0] == F.ACK
        ftp.send(F.CREATE_DIRECTORY, b"retry\0", seq=seq)
        assert ftp.reply(seq, F.CREATE_DIRECTORY)[0] == F.ACK
        assert ftp.nak(F.CREATE_DIRECTORY, b"retry\0") == F.FILE_EXISTS

        # Sessions a vanished client left open: refused while fresh, reclaimed once idle; ResetSessions.
        vanished = Client(stack.gcs_url(), source_component=191)
        try:
            vanished.wait_heartbeat()
            gone = RawFtp(vanished, stack.sysid())
            for n in range(F.MAX_SESSIONS):
                assert gone.ask(F.OPEN_FILE_RO, b"/metadata/general.json\0", session=n)[0] == F.ACK
        finally:
            vanished.close()
        assert ftp.nak(F.OPEN_FILE_RO, b"/metadata/general.json\0", session=9) == F.NO_SESSIONS_AVAILABLE
        time.sleep(F.SESSION_IDLE_S + 0.5)
        gcs.drain()              # the telemetry of the wait filled the socket: the reply would be dropped
        code, _, session = ftp.ask(F.OPEN_FILE_RO, b"/metadata/general.json\0", session=9)
        assert code == F.ACK and session == 9, "an idle session of a vanished client was not reclaimed"
        assert ftp.ask(F.RESET_SESSIONS)[0] == F.ACK
        assert ftp.nak(F.READ_FILE, session=9, size=10) == F.INVALID_SESSION
        for n in range(F.MAX_SESSIONS):
            assert ftp.ask(F.OPEN_FILE_RO, b"/metadata/general.json\0", session=n)[0] == F.ACK
        assert ftp.ask(F.RESET_SESSIONS)[0] == F.ACK

        # Through all of it the autopilot's handler never failed and the vehicle still answers.
        assert gcs.recv("STATUSTEXT", 1, lambda m: "FILE_TRANSFER_PROTOCOL" in m.text) is None
        assert gcs.recv("HEARTBEAT", 3) is not None
    finally:
        gcs.close()
