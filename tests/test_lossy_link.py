"""Mission and parameter transfers over a GCS link that drops datagrams both ways, run by QGroundControl's
own timeouts and retries (tests/qgc_transfers.py) through a seeded lossy relay. The stored mission is
then read over the vehicle's TCP link, which loses nothing. It is always the last upload the client
saw acknowledged, never a partial one. `make bench --only loss` prints the rates at 10/30/50 %.
"""
from tests import lossy_link, qgc_transfers as qgc
from tests.mavclient import Client
from tests.test_pymavlink_rover import download


def _stored_over_tcp(session):
    direct = Client(session.stack.tcp_url())
    try:
        direct.wait_heartbeat()
        return [(m.command, m.x, m.y) for m in download(direct)]
    finally:
        direct.close()


def _as_stored(items):
    return [(command, x, y) for command, _, _, (x, y, _) in items]


def test_qgc_transfers_succeed_at_30_percent_loss(tmp_path):
    session = lossy_link.LossySession(tmp_path, loss=0.3, seed=7)
    try:
        # All three of QGC's list requests are lost 0.3^3 = 2.7 % of the time; its user then reconnects.
        params = session.connect() or session.connect()
        assert params is not None and "MPC_XY_CRUISE" in params, session.tally.failures
        last_acked = None
        for i in range(3):
            items = lossy_link.mission(20, seed=i)
            if session.upload_and_check(items):
                last_acked = items
        t = session.tally
        assert t.uploads_ok == 3, t.failures
        assert not any("not the list" in f for f in t.failures), t.failures
        assert t.downloads_ok >= 2, t.failures
        assert _stored_over_tcp(session) == _as_stored(last_acked)
        for i in range(4):
            session.set_param("MPC_XY_CRUISE", 1.5 + 0.25 * i)
        assert t.params_ok >= 2, f"{t.params_ok}/{t.params} PARAM_SETs confirmed"
        # QGC gives up on about 1 PARAM_SET in 16 at 30 %; its user sets the value again.
        assert any(qgc.param_set(session.client, "MPC_XY_CRUISE", 2.75) for _ in range(3))
        direct = Client(session.stack.tcp_url())
        try:
            direct.wait_heartbeat()
            direct.mav.param_request_read_send(*direct.target, b"MPC_XY_CRUISE", -1)
            assert direct.recv("PARAM_VALUE", 3, lambda m: m.param_id == "MPC_XY_CRUISE").param_value == 2.75
        finally:
            direct.close()
    finally:
        session.close()
    assert "Traceback" not in session.stack.log()


def test_qgc_mission_uploads_at_50_percent_loss_are_whole_or_not_at_all(tmp_path):
    session = lossy_link.LossySession(tmp_path, loss=0.5, seed=11)
    try:
        session.client.wait_heartbeat(timeout=20)
        before = _stored_over_tcp(session)
        for i in range(3):
            items = lossy_link.mission(15, seed=10 + i)
            t = session.tally
            t.uploads += 1
            try:
                qgc.upload(session.client, items)
                t.uploads_ok += 1
                acked = True
            except qgc.TransferFailed as exc:
                t.failures.append(str(exc))
                acked = False
            stored = _stored_over_tcp(session)
            if acked:
                assert stored == _as_stored(items)
            else:       # the list as it was, or whole if only the final ACK was lost: never partial
                assert stored in (before, _as_stored(items)), "a partial mission was stored"
            before = stored
        # About 9 uploads in 10 succeed at 50 % (`make bench --only loss`); 2 of 3 would fail CI 3 % of
        # the time, so this asks for one. What matters here is that none is stored in part.
        assert session.tally.uploads_ok >= 1, session.tally.failures
    finally:
        session.close()
