"""The world's end of the plant link, driven by a hand-written autopilot over a real TCP socket:
the lockstep exchange rate, the ground truth's default rate and SET_MESSAGE_INTERVAL for it, and
COMMAND_ACK for commands on the link (DESIGN section 3). And the autopilot's end when its world
vanishes and a new one comes up."""
import contextlib
import math
import os
import socket
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from bridge.ports import ports_for  # noqa: E402
from bridge.simulator_link import TRUTH_DEFAULT_RATE_HZ  # noqa: E402
from bridge.world import VehicleSpec, World  # noqa: E402
from tests.bench.harness import ROOT, process_cpu_s  # noqa: E402

HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION


class FakeAutopilot:
    """Answers every HIL_SENSOR with HIL_ACTUATOR_CONTROLS and counts what arrives between them."""

    def __init__(self, port):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.mav = mavlink.MAVLink(None, 1, 1)
        self.pending = []

    def send(self, msg):
        self.sock.sendall(msg.pack(self.mav))

    def messages(self):
        while True:
            if self.pending:
                yield self.pending.pop(0)
                continue
            data = self.sock.recv(65536)
            assert data, "the world closed the plant link"
            self.pending.extend(self.mav.parse_buffer(data) or [])

    def cycles(self, n, controls=(0.0,) * 16):
        """Run n lockstep cycles; per cycle, the types that came with (before) its HIL_SENSOR."""
        out, batch = [], []
        for msg in self.messages():
            batch.append(msg.get_type())
            if msg.get_type() == "HIL_SENSOR":
                out.append((msg.time_usec, batch))
                batch = []
                self.send(mavlink.MAVLink_hil_actuator_controls_message(msg.time_usec, list(controls), 0, 0))
                if len(out) == n:
                    return out

    def command(self, command, *params):
        params = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(0, 0, command, 0, *params))


@contextlib.contextmanager
def running_world(kind, offset):
    """A world at --speedup max in a thread of this process, until the block ends: (world, port)."""
    port = ports_for(0, offset).plant_tcp
    world = World([VehicleSpec(kind, port)], speedup=math.inf, log=lambda text: None)
    stop = threading.Event()
    thread = threading.Thread(target=lambda: (world.wait_for_autopilots(10),
                                              world.run(should_stop=stop.is_set)), daemon=True)
    thread.start()
    try:
        yield world, port
    finally:
        stop.set()
        thread.join(10)
        world.close()


def truth_per_cycle(cycles):
    return sum("HIL_STATE_QUATERNION" in batch for _, batch in cycles) / len(cycles)


def test_heli_truth_rate_default_and_on_request():
    with running_world("heli", 61) as (world, port):
        ap = FakeAutopilot(port)
        cycles = ap.cycles(400)                          # one simulated second at 400 Hz
        steps = [b - a for (a, _), (b, _) in zip(cycles, cycles[1:])]
        assert set(steps) == {2500}, "HIL_SENSOR every 2.5 ms of simulated time"
        assert abs(truth_per_cycle(cycles) * 400 - TRUTH_DEFAULT_RATE_HZ) <= 1

        ap.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, HIL_STATE_QUATERNION, 2500)
        acks = [b for _, batch in ap.cycles(40) for b in batch if b == "COMMAND_ACK"]
        assert acks == ["COMMAND_ACK"]
        assert truth_per_cycle(ap.cycles(100)) == 1.0, "truth with every HIL_SENSOR once asked"

        ap.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, HIL_STATE_QUATERNION, -1)
        ap.cycles(40)
        assert truth_per_cycle(ap.cycles(100)) == 0.0
        ap.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, HIL_STATE_QUATERNION, 0)
        ap.cycles(40)
        assert abs(truth_per_cycle(ap.cycles(400)) * 400 - TRUTH_DEFAULT_RATE_HZ) <= 1


def test_commands_on_the_plant_link_are_answered():
    with running_world("heli", 62) as (world, port):
        ap = FakeAutopilot(port)
        ap.cycles(5)
        results = []
        for command, params in ((mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mavlink.MAVLINK_MSG_ID_ATTITUDE, 1000)),
                                (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (HIL_STATE_QUATERNION, math.nan)),
                                (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,))):
            ap.command(command, *params)
            for msg in ap.messages():
                if msg.get_type() == "COMMAND_ACK":
                    results.append((msg.command, msg.result))
                    break
                if msg.get_type() == "HIL_SENSOR":
                    ap.send(mavlink.MAVLink_hil_actuator_controls_message(msg.time_usec, [0.0] * 16, 0, 0))
        assert results == [(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_DENIED),
                           (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_DENIED),
                           (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_UNSUPPORTED)]
        assert abs(truth_per_cycle(ap.cycles(400)) * 400 - TRUTH_DEFAULT_RATE_HZ) <= 1, "rate unchanged"


def test_rover_world_steps_at_its_sensor_rate_with_truth_every_cycle():
    with running_world("rover", 63) as (world, port):
        assert world.rate_hz == 50.0
        ap = FakeAutopilot(port)
        t0 = time.monotonic()
        cycles = ap.cycles(100, controls=[0.6, 0.6, 0.6, 0.6] + [0.0] * 12)
        assert time.monotonic() - t0 < 30
        assert {b - a for (a, _), (b, _) in zip(cycles, cycles[1:])} == {20000}
        assert truth_per_cycle(cycles) == 1.0                  # 50 Hz: the default rate
        assert world.slots[0].plant.speed_m_s > 0.5, "the plant moved under the held controls"


def test_autopilot_idles_while_the_world_is_gone_and_reconnects(tmp_path):
    """The autopilot's end: the simulator vanishes (its socket closes), the autopilot says so, waits
    without burning the core, and resumes lockstep with a new world on the same port."""
    ports = ports_for(0, 64, 15064)
    cmd = [sys.executable, "-m", "firmware_sim", "--vehicle", "heli", "--instance", str(ports.instance),
           "--gcs-port", str(ports.gcs_udp), "--param-file", str(tmp_path / "p.json")]
    lines = []
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    try:
        for round_ in ("first", "second"):
            with running_world("heli", 64) as (world, _):
                deadline = time.monotonic() + 20
                while world.slots[0].replies < 400 and time.monotonic() < deadline:
                    time.sleep(0.05)
                assert world.slots[0].replies >= 400, f"{round_} world: {world.slots[0].replies} replies in 20 s"
            if round_ == "first":                       # the world is gone: no listener on the port now
                time.sleep(0.5)
                cpu0 = process_cpu_s(proc.pid)
                time.sleep(2.0)
                idle_cpu_s = process_cpu_s(proc.pid) - cpu0
                assert idle_cpu_s < 0.4, f"the autopilot used {idle_cpu_s:.2f} s of CPU in 2 s without a simulator"
        assert proc.poll() is None, "the autopilot exited"
    finally:
        proc.terminate()
        proc.wait(10)
    text = "".join(lines)
    assert text.count("[plant] link lost") >= 1 and text.count("[plant] connected to simulator") == 2, text
