"""Property-based fuzzing, the bounded part (`make fuzz` is the long one): hypothesis draws messages of
the whole common dialect from its definitions (extreme values, out-of-range enums, full arrays,
non-UTF-8 names, the vehicle's own sysid as target) in MAVLink 1 and 2 frames, some damaged, and
sends them to a live helicopter autopilot's GCS, MAVSDK and TCP ports and to a live world's plant
port; the X-Plane decoder gets random and mutated datagrams. Properties: after every batch the
port's owner still answers; then every process is alive, no log holds a traceback or a swallowed
error, and the vehicle's parameters and lists are as at the start plus what it acknowledged to the
PARAM_SETs and mission writes sent one at a time. Deterministic (derandomize, no database).
"""
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz import harness, writes
from tests.fuzz import strategies as S

CASES = {"gcs": 300, "offboard": 150, "tcp": 150, "plant": 200, "xplane": 600, "param_set": 60, "lists": 15}


def _settings(cases):
    return settings(max_examples=cases, derandomize=True, database=None, deadline=None,
                    suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    rig = harness.Rig(tmp_path_factory.mktemp("fuzz"))
    yield rig
    rig.close()


def _batches(rig, target):
    names = rig.message_names(target)
    messages = S.gcs_message(rig.sysid, rig.param_names) if target != "plant" else S.messages_of(names, 1)
    srcs = ((250, 190), (255, 0), (rig.sysid, 1))
    return st.lists(S.frames(messages, srcs), min_size=1, max_size=6)


def _fuzz_port(rig, target):
    port = rig.port(target)
    rig.new_failures()

    @_settings(CASES[target])
    @given(_batches(rig, target))
    def the_port_still_answers(frames):
        port.send(harness.datagrams(frames, lambda: 3, port.stream))
        assert rig.sync(target), f"{target}: no answer after {[f.hex() for f in frames]}"
    the_port_still_answers()
    tracebacks, failures = rig.new_failures()
    assert not tracebacks and not failures and not rig.dead(), tracebacks + failures + rig.dead()


@pytest.mark.parametrize("target", ["gcs", "offboard", "tcp", "plant"])
def test_fuzzed_frames_leave_every_port_answering(rig, target):
    _fuzz_port(rig, target)


def test_the_xplane_decoder_only_refuses(rig):
    decoder = rig.port("xplane")

    @_settings(CASES["xplane"])
    @given(st.lists(S.xplane_datagram(decoder.indices), min_size=1, max_size=4))
    def never_more_than_a_protocol_error(packets):
        decoder.send(packets)
        assert not decoder.crashes, decoder.crashes[:5]
    never_more_than_a_protocol_error()
    assert decoder.link.counters["frames"] > 0, "no datagram ever made a frame: the fuzz missed the link's core"


def test_only_acknowledged_writes_change_the_vehicle(rig):
    """Runs after the ports' tests (file order): PARAM_SETs and list writes with extreme values, one at
    a time; then the vehicle still answers and holds what it acknowledged, nothing else."""
    @_settings(CASES["param_set"])
    @given(writes.param_set(rig.sysid, rig.param_names))
    def param_sets(msg):
        writes.write_param(rig.client, rig.ledger, msg)

    @_settings(CASES["lists"])
    @given(writes.list_write(rig.sysid))
    def list_writes(write):
        writes.write_list(rig.client, rig.ledger, *write)
    param_sets()
    list_writes()
    led = rig.ledger
    assert led.param_changes > 0 and led.lists_accepted > 0, \
        f"of {led.param_writes} PARAM_SETs {led.param_changes} changed a value, {led.lists_accepted} lists " \
        f"accepted; {rig.final_checks()}; log: {rig.logs()[0][-3000:]}"
    problems = rig.final_checks()
    tracebacks, failures = rig.new_failures()
    assert not problems and not tracebacks and not failures, problems + tracebacks + failures
