"""The co-simulation link between the world and a vehicle that hosts its own plant (DESIGN 3).

A vehicle on the internal plant steps its physics inside its autopilot's process; the world meets it
once per co-simulation step (`--cosim-rate`, 50 Hz of simulated time by default) to exchange what the
vehicles share and to grant the next step. Every vehicle runs a step on what the world sent at its
start, so a run is deterministic for a seed however the processes are scheduled.

Transport: one end of a Unix stream socket pair made by `bridge up` and inherited by the vehicle's
process: no address, no port, nothing else can join it. Messages: MAVLink 2, common dialect, so the
link records into a tlog and reads in any MAVLink tool like the others (it is recorded as the
vehicle's "plant" link). Step k runs simulated time from k * T to (k + 1) * T, T = the step in us.

  vehicle -> world, once on connecting
    HEARTBEAT                  its MAV_TYPE and system id: the vehicle is ready for step 0
  world -> vehicle, at the start of step k
    ODOMETRY  (one per deck)   a UGV's deck it may touch, at k T: header system id = that UGV's,
                               pose and velocity in local NED (frame and child frame MAV_FRAME_LOCAL_NED),
                               yaw rate as yawspeed
    COMMAND_INT MAV_CMD_USER_1 the grant: x = k, y = T [us], param2 = n, the steps to run (k .. k + n - 1),
                               param1 = charging power [W] (the helicopter is parked on a deck with
                               its motor off), param3 = 1: report the last step only (nobody records
                               the others), param4 = the wall time [s] the world paces the n steps over
                               (0: as fast as it can; the next grant is due by then). n > 1 only while
                               the vehicle shares nothing with the others (one exchange, n steps)
  vehicle -> world, at the end of each step k of the grant, or of the last (param3), its ground truth at
  (k + 1) T
    ODOMETRY                   pose, velocity (local NED), body rates
    EXTENDED_SYS_STATE         landed_state ON_GROUND (touching the ground or a deck) / IN_AIR: on a change
    HIL_ACTUATOR_CONTROLS      the outputs it held (flags: MAV_MODE_FLAG_SAFETY_ARMED): when arming or the
                               motor's state changes, and once a simulated second
    BATTERY_STATUS             volts, amps, remaining %, current_consumed = mAh used from full: at step 0
                               and once a simulated second
  and after the grant's last step
    COMMAND_ACK MAV_CMD_USER_1 the steps are done: result_param2 = the last k; progress = 1 while a GCS
                               client watches the vehicle (its telemetry would come in bursts of a
                               batch: the world keeps batches short then), else 0

A vehicle between two steps extrapolates the decks over the step (constant speed and yaw rate).
A vehicle whose process has gone is held still where it last reported (its deck too) until a new
process takes its place on a new link (CosimSlot.relink) and reports again from the step it joins.
Positions are float32 on the wire: well under a millimetre within kilometres of home.
"""
import math
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from mavwire import Decoder, Encoder

from .plants.state import TruthState
from .vehicles import battery_capacity_ah

COSIM_STEP = mavlink.MAV_CMD_USER_1
DEFAULT_RATE_HZ = 50.0
LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
NO_COVARIANCE = [math.nan] + [0.0] * 20           # ODOMETRY: "unknown" (first element NaN)
TO_VEHICLE = (mavlink.MAVLink_odometry_message, mavlink.MAVLink_command_int_message)
TO_WORLD = (mavlink.MAVLink_heartbeat_message, mavlink.MAVLink_odometry_message,
            mavlink.MAVLink_battery_status_message, mavlink.MAVLink_extended_sys_state_message,
            mavlink.MAVLink_hil_actuator_controls_message, mavlink.MAVLink_command_ack_message)
RECV_BYTES = 1 << 16
ODOMETRY_HEAD_FIELDS = 11         # time_usec .. yawspeed: the pose; the covariances are not read


def socket_pair():
    """(world end, vehicle end): the vehicle end is inherited by the vehicle's process."""
    world_end, vehicle_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    world_end.setblocking(False)
    return world_end, vehicle_end


def step_us(rate_hz: float) -> int:
    return int(round(1e6 / rate_hz))


@dataclass
class Pose:
    """What one vehicle reports of itself, and what a deck is to the others (SI, local NED)."""
    time_us: int
    pos: tuple
    vel: tuple
    quat: tuple
    rates: tuple


def yaw_of(quat) -> float:
    w, x, y, z = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class OdometryFramer:
    """ODOMETRY frames of poses from one encoder: the pose packed into the head of the payload, the
    constant rest (covariances unknown, frames, estimator type) packed once. Every step sends one."""

    HEAD = struct.Struct("<Q13f")       # time_usec, x, y, z, q[4], vx, vy, vz, rollspeed, pitchspeed, yawspeed

    def __init__(self, encoder):
        self.frame = encoder.payload_framer(mavlink.MAVLink_odometry_message)
        whole = mavlink.MAVLink_odometry_message(0, LOCAL_NED, LOCAL_NED, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                                 NO_COVARIANCE, NO_COVARIANCE, 0, mavlink.MAV_ESTIMATOR_TYPE_NAIVE, 100)
        payload = struct.pack("<Q13f42f4Bb", *whole_wire(whole))
        self.tail = payload[self.HEAD.size:]
        self.head = self.HEAD.pack

    def __call__(self, pose: Pose) -> bytes:
        return self.frame(self.head(pose.time_us, *pose.pos, *pose.quat, *pose.vel, *pose.rates) + self.tail)

    def of_truth(self, time_us, t) -> bytes:
        """Of a plant's truth (plant_abi.h COOP_T_* values: pos, vel, quat, rates)."""
        return self.frame(self.head(time_us, t[0], t[1], t[2], t[6], t[7], t[8], t[9], t[3], t[4], t[5],
                                    t[10], t[11], t[12]) + self.tail)


def whole_wire(msg):
    """An ODOMETRY message's field values in wire order (arrays flattened)."""
    m = msg
    return (m.time_usec, m.x, m.y, m.z, *m.q, m.vx, m.vy, m.vz, m.rollspeed, m.pitchspeed, m.yawspeed,
            *m.pose_covariance, *m.velocity_covariance, m.frame_id, m.child_frame_id, m.reset_counter,
            m.estimator_type, m.quality)


def pose_of(msg) -> Pose:
    return Pose(msg.time_usec, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), tuple(msg.q),
                (msg.rollspeed, msg.pitchspeed, msg.yawspeed))


class Link:
    """One end of the link: framing, and reads that never block."""

    def __init__(self, sock, sysid, receives, heads=None):
        self.sock = sock
        self.encoder = Encoder(sysid, 1, TO_WORLD + TO_VEHICLE)
        self.decoder = Decoder(receives, heads)
        self.tap = None                 # callable("in" | "out", raw bytes): the recorder's copy

    def fileno(self):
        return self.sock.fileno()

    def send(self, data: bytes) -> bool:
        if self.tap:
            self.tap("out", data)
        try:
            self.sock.sendall(data)
            return True
        except OSError:
            return False

    def receive(self):
        """The messages waiting, or None once the other end has gone."""
        try:
            data = self.sock.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            return None
        if self.tap:
            self.tap("in", data)
        return self.decoder.feed(data)

    def close(self):
        self.sock.close()


class CosimSlot:
    """The world's side of one hosted vehicle: its link, what it last reported, the step it runs."""

    hosted = True

    def __init__(self, world, index, spec, sock):
        self.world = world
        self.index = index
        self.spec = spec
        self.kind = spec.kind
        self.sysid = spec.sysid
        self.label = f"{spec.kind}{index}"
        self.link = Link(sock, 0, TO_WORLD, heads={mavlink.MAVLink_odometry_message: ODOMETRY_HEAD_FIELDS})
        self.link.tap = self._tap
        self.truth = TruthState(pos_ned_m=list(spec.spawn_ned_m))
        self.pose = None                # the last reported Pose
        self.reports = deque()          # (time_us, Pose, other state) of steps the world has not reached yet
        self._extras = {}
        self.capacity_mah = battery_capacity_ah(spec.kind) * 1000.0
        self.controls = [0.0] * 16
        self.on_ground = True
        self.ready = False              # HEARTBEAT received: it runs steps
        self.awaiting = False
        self.watched = False            # a GCS client watches it (as of its last report)
        self.granted_to, self.step_us = 0, 0   # the step its grants run up to (exclusive), their length
        self.reported_us = 0            # the simulated time of the last step it reported
        self.known_us = 0               # ... of the last report the world has reached (self.truth)
        self.asked_at_wall = 0.0
        self.gone = False
        self.answered = False           # it has run a granted step: its autopilot is up, not only its plant
        self._deck_framer = None

    def _tap(self, direction, data):
        world = self.world
        if world.tap:       # a report is stamped with the end of the steps it reports, a grant with their start
            world.tap_at_s = self.granted_to * self.step_us * 1e-6 if direction == "in" else None
            world.tap(self.index, direction, data)
            world.tap_at_s = None

    def waiting(self) -> bool:
        return self.awaiting

    def stop_waiting(self):
        self.awaiting = False

    def grant(self, index, step_us, decks: bytes, charge_w: float, steps=1, every_step=True, pace_s=0.0):
        """Send steps index .. index + steps - 1: the decks it may touch, then the grant."""
        frame = self.link.encoder.pack(mavlink.MAVLink_command_int_message, self.sysid, 1, 0, COSIM_STEP, 0, 0,
                                       charge_w, float(steps), 0.0 if every_step else 1.0, pace_s, index, step_us,
                                       0.0)
        self.granted_to, self.step_us = index + steps, step_us
        if self.link.send(decks + frame):
            self.awaiting = True
            self.asked_at_wall = time.monotonic()
        else:
            self._lost("send failed")

    def read(self):
        """A report: each step's state is queued until the world reaches that step (apply())."""
        msgs = self.link.receive()
        if msgs is None:
            self._lost("closed the link")
            return
        extras = self._extras
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id == mavlink.MAVLINK_MSG_ID_ODOMETRY:
                self.reported_us = msg.time_usec
                self.reports.append((msg.time_usec, pose_of(msg), extras))
                extras = self._extras = {}
            elif msg_id == mavlink.MAVLINK_MSG_ID_COMMAND_ACK:
                self.awaiting = False
                self.answered = True
                self.watched = msg.progress == 1
            elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                if not self.ready:
                    self.ready = True
                    self.world.log(f"[world] {self.label}: autopilot connected (hosted plant)")
            else:
                extras[msg_id] = msg

    def apply(self, time_us):
        """The reported state of the step that ends at time_us (and of any before it). While no
        process runs the vehicle, it stands still: what the world holds is known at every step."""
        if self.gone or not self.ready:
            self.known_us = time_us
            return
        t = self.truth
        reports = self.reports
        while reports and reports[0][0] <= time_us:
            self.known_us, pose, extras = reports.popleft()
            self.pose = pose
            t.pos_ned_m, t.vel_ned_m_s, t.quat_wxyz = list(pose.pos), list(pose.vel), list(pose.quat)
            t.omega_body_rad_s = list(pose.rates)
            if extras:
                self._apply_extras(extras)

    def _apply_extras(self, extras):
        t = self.truth
        battery = extras.get(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS)
        if battery is not None:
            t.battery_voltage_v = battery.voltages[0] / 1000.0
            t.battery_current_a = battery.current_battery / 100.0
            t.battery_remaining = max(0.0, 1.0 - battery.current_consumed / self.capacity_mah)
        state = extras.get(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
        if state is not None:
            self.on_ground = t.on_ground = state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        controls = extras.get(mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
        if controls is not None:
            self.controls = controls.controls

    def deck_framer(self):
        """ODOMETRY with this UGV's system id: its deck goes to the helicopters under its name."""
        if self._deck_framer is None:
            self._deck_framer = OdometryFramer(Encoder(self.sysid, 1, (mavlink.MAVLink_odometry_message,)))
        return self._deck_framer

    def _lost(self, why):
        if not self.gone:
            self.world.log(f"[world] {self.label}: autopilot {why} at t={self.world.time_s:.2f}s; "
                           "holding the vehicle still where it was")
        self.gone = True
        self.awaiting = False
        self.world.unwatch(self.link.sock)
        self._hold_still()

    def _hold_still(self):
        """Where it last reported, at rest, motor off (the decks near it stop with it)."""
        self.reports.clear()
        t = self.truth
        t.vel_ned_m_s, t.omega_body_rad_s = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        self.controls = [0.0] * 16
        if self.pose is not None:
            self.pose = Pose(self.pose.time_us, self.pose.pos, (0.0, 0.0, 0.0), self.pose.quat, (0.0, 0.0, 0.0))

    def relink(self):
        """A new link for the process that takes the vehicle over (it has gone): the world's end is
        watched; returns the vehicle's end, to hand down. The vehicle joins at the next step granted."""
        if not self.gone:
            self._lost("exited")
        self.link.close()
        world_end, vehicle_end = socket_pair()
        self.link = Link(world_end, 0, TO_WORLD, heads={mavlink.MAVLink_odometry_message: ODOMETRY_HEAD_FIELDS})
        self.link.tap = self._tap
        now = self.world.step_count // self.world.cosim_steps
        self.granted_to = now
        self.reported_us = self.known_us = now * self.world.cosim_step_us
        self._extras = {}
        self.ready = self.gone = self.awaiting = self.answered = False
        self.world.watch(world_end, self.read)
        return vehicle_end

    def close(self):
        if not self.gone:
            self.world.unwatch(self.link.sock)
        self.link.close()
