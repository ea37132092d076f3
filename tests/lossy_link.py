"""A GCS behind a bad radio: a real stack whose GCS link runs through a relay that drops a share of
the datagrams both ways (seeded), and QGroundControl's transfers over it (tests/qgc_transfers.py).
The lossy-link tests and the loss bench use it.
"""
import math
import socket
import time
from dataclasses import dataclass, field

from pymavlink import mavutil

from tests import qgc_transfers as qgc
from tests.conftest import start_stack
from tests.mavclient import Client
from tests.udp_relay import Relay

M = mavutil.mavlink
HOME = (39.6766, -104.9619)


def mission(items_n, seed=0):
    """A rover survey of `items_n` waypoints, different for each seed (so a stale list cannot pass)."""
    out = []
    for i in range(items_n):
        north_m, east_m = 5.0 + 3.0 * i, 4.0 * ((i + seed) % 5)
        lat = HOME[0] + north_m / 111_000.0
        lon = HOME[1] + east_m / (111_000.0 * math.cos(math.radians(HOME[0])))
        out.append((M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0.5, 0, math.nan),
                    (int(lat * 1e7), int(lon * 1e7), 0.0)))
    return out


def _free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Tally:
    loss: float
    uploads_ok: int = 0
    uploads: int = 0
    upload_s: list = field(default_factory=list)
    downloads_ok: int = 0           # downloads that returned exactly what was uploaded last
    downloads: int = 0
    params_ok: int = 0
    params: int = 0
    param_list_s: float = math.nan   # nan: the download failed
    failures: list = field(default_factory=list)

    def median_upload_s(self):
        ok = sorted(self.upload_s)
        return ok[len(ok) // 2] if ok else math.nan


class LossySession:
    """One rover stack whose GCS link loses `loss` of its datagrams each way."""

    def __init__(self, tmp_path, loss, seed=0, vehicles=("rover",)):
        self.client_port = _free_udp_port()
        self.relay = Relay(0, self.client_port, loss_probability=loss, seed=seed)
        relay_port = self.relay.front.getsockname()[1]
        self.stack = start_stack(str(tmp_path), vehicles=vehicles, speedup="1",
                                 extra=("--gcs-port", str(relay_port)))
        self.client = Client(f"udpin:127.0.0.1:{self.client_port}")
        self.tally = Tally(loss)

    def connect(self):
        """QGC's first steps: the vehicle's HEARTBEAT, then every parameter. {name: value} or None."""
        self.client.wait_heartbeat(timeout=20)
        started = time.monotonic()
        try:
            params = qgc.param_list(self.client)
        except qgc.TransferFailed as exc:
            self.tally.failures.append(f"parameter download: {exc}")
            return None
        self.tally.param_list_s = time.monotonic() - started
        return params

    def upload_and_check(self, items, mission_type=0):
        """One QGC upload; if it succeeded, one QGC download that must return the same list."""
        t = self.tally
        t.uploads += 1
        started = time.monotonic()
        try:
            qgc.upload(self.client, items, mission_type)
        except qgc.TransferFailed as exc:
            t.failures.append(f"upload {t.uploads}: {exc}")
            return False
        t.uploads_ok += 1
        t.upload_s.append(time.monotonic() - started)
        t.downloads += 1
        try:
            stored = qgc.download(self.client, mission_type)
        except qgc.TransferFailed as exc:
            t.failures.append(f"download {t.downloads}: {exc}")
            return True
        if [(m.command, m.x, m.y) for m in stored] == [(c, x, y) for c, _, _, (x, y, _) in items]:
            t.downloads_ok += 1
        else:
            t.failures.append(f"download {t.downloads}: not the list uploaded")
        return True

    def set_param(self, name, value):
        self.tally.params += 1
        ok = qgc.param_set(self.client, name, value)
        self.tally.params_ok += ok
        return ok

    def close(self):
        self.client.close()
        self.stack.stop()
        self.relay.close()


def run(tmp_path, loss, uploads, items_n, param_sets, seed=0, progress=None):
    """Connect, `uploads` missions of `items_n` items (each read back), `param_sets` PARAM_SETs."""
    session = LossySession(tmp_path, loss, seed)
    try:
        session.connect()
        for i in range(uploads):
            session.upload_and_check(mission(items_n, seed=i))
            if progress:
                progress(f"  {loss:.0%} loss: upload {i + 1}/{uploads}")
        for i in range(param_sets):
            session.set_param("MPC_XY_CRUISE", 1.0 + 0.25 * (i % 8))
        return session.tally, session.stack.log()
    finally:
        session.close()
