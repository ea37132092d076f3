"""The writes phase: PARAM_SET and mission uploads with extreme values, one at a time, each answer
recorded. The random stream sends these only addressed to another system (which must change
nothing); here, addressed to the vehicle, every value it states after a PARAM_SET (PARAM_VALUE) and
every list it accepts (MISSION_ACK ACCEPTED, then read back) becomes what it must hold at the end.
A stream that raced writes against each other could not say which acknowledgement came last.
"""
from hypothesis import strategies as st

from . import strategies as S
from . import vehicle
from .dialect import M

MISSION_TYPES = (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY)


class Ledger:
    """What the vehicle must hold: its parameters and lists at the start, plus what it acknowledged."""

    def __init__(self, client):
        self.params = vehicle.read_params(client)
        self.lists = {t: vehicle.download_mission(client, t) for t in MISSION_TYPES}
        self.param_writes = self.param_changes = self.list_writes = self.lists_accepted = 0

    def differences(self, client):
        """[problems]: what the vehicle holds now against what it should."""
        problems = []
        now = vehicle.read_params(client)
        for name in sorted(set(now) | set(self.params)):
            if now.get(name) != self.params.get(name):
                problems.append(f"parameter {name}: {now.get(name)!r}, acknowledged {self.params.get(name)!r}")
        for t, expected in self.lists.items():
            held = vehicle.download_mission(client, t)
            if held != expected:
                problems.append(f"mission type {t}: holds {held}, acknowledged {expected}")
        return problems


def param_set(sysid, param_names):
    """PARAM_SET to the vehicle: a name it knows most of the time, any value and type."""
    return S.message("PARAM_SET", sysid, param_names).map(lambda m: _to(m, sysid))


def list_write(sysid):
    """(opening message, items): a MISSION_COUNT, WRITE_PARTIAL_LIST or CLEAR_ALL, and items to serve."""
    opening = st.sampled_from(["MISSION_COUNT", "MISSION_COUNT", "MISSION_WRITE_PARTIAL_LIST", "MISSION_CLEAR_ALL"])
    items = st.lists(S.message("MISSION_ITEM_INT", sysid), max_size=5)
    count = st.one_of(st.integers(0, 6), st.sampled_from([65535, 1000]))
    return st.tuples(opening.flatmap(lambda n: S.message(n, sysid)), items, count).map(
        lambda t: (_opening(t[0], sysid, t[2], len(t[1])), t[1]))


def _to(msg, sysid):
    msg.target_system, msg.target_component = sysid, 1
    return msg


def _opening(msg, sysid, count, n_items):
    msg = _to(msg, sysid)
    if msg.get_type() == "MISSION_COUNT":
        msg.count = count if count > 6 else n_items       # mostly as many as we will serve
    return msg


def write_param(client, ledger, msg):
    """Send one PARAM_SET; the PARAM_VALUE that answers it (if any) is what the vehicle now holds. A
    refusal is a PARAM_ERROR, followed by the value that stays when the name exists."""
    client.drain()
    client.mav.send(msg)
    ledger.param_writes += 1
    reply = client.recv(["PARAM_VALUE", "PARAM_ERROR"], 2.0)
    if reply is not None and reply.get_type() == "PARAM_ERROR":
        reply = client.recv("PARAM_VALUE", 0.2)
    if reply is not None:
        name, value = reply.param_id, vehicle.raw(reply.param_value)
        if ledger.params.get(name) != value:
            ledger.param_changes += 1
        ledger.params[name] = value


def write_list(client, ledger, opening, items):
    """Open an upload (or clear) and serve the items the vehicle asks for; on ACCEPTED, read back the
    list(s) it changed: those are what it must hold from now on."""
    client.drain()
    client.mav.send(opening)
    ledger.list_writes += 1
    while True:
        msg = client.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 1.0)
        if msg is None:
            break
        if msg.get_type() == "MISSION_ACK":
            if msg.type == M.MAV_MISSION_ACCEPTED:
                ledger.lists_accepted += 1
            break
        if 0 <= msg.seq < len(items):
            item = items[msg.seq]
            item.seq, item.mission_type = msg.seq, msg.mission_type
            item.target_system, item.target_component = client.target
            client.mav.send(item)
        else:
            client.mav.mission_ack_send(*client.target, M.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
    # Read back every list, accepted or not: an unacknowledged change shows at the end all the same,
    # and an accepted one becomes the reference.
    if msg is not None and msg.get_type() == "MISSION_ACK" and msg.type == M.MAV_MISSION_ACCEPTED:
        for t in MISSION_TYPES:
            ledger.lists[t] = vehicle.download_mission(client, t)
