"""A vehicle's plant hosted in its autopilot's process (DESIGN 1, 3): the bridge's physics, sensors
and wind for one vehicle, stepped by the autopilot's own compiled loop through plant_abi.h, and its
end of the co-simulation link to the world (bridge/cosim.py).

This is the narrow interface the autopilot knows a hosted plant by:
  fileno()                     the world's link, readable when a step is granted
  receive()                    the grants since the last call: [Grant], or None once the world is gone
  abi                          the address of the coop_plant (plant_abi.h) its compiled loop calls
  rate_hz, period_us, period_s the control cycle: 400 Hz for a helicopter, 50 Hz for a rover
  events(now_us)               (HIL_GPS, LANDING_TARGET, BATTERY_STATUS) messages that became due, or None
  step_done(grant, cycle, controls, armed)  a co-simulation step of the grant ended at this cycle
  finish(grant, watched)       the grant's steps are done: the report goes to the world (watched: a
                               GCS client listens to the vehicle, so the world keeps batches short)
  close()
  truth_geodetic(), truth_ned()  for the autopilot's debugging estimator (SITL_EST_TRUTH)
The entry point of the vehicle's process composes it (firmware_sim/__main__.py, `--plant hosted`).
"""
import ctypes
import math
import socket
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from geodesy import LocalFrame

from . import cosim, sensor_messages, vehicles
from .plants import clib
from .plants.heli import HeliPlant
from .sensors import SensorNoise

TRUTH_N = 20                      # plant_abi.h COOP_TRUTH_N
KIND_CODE = {"rover": 1, "heli": 2}
MAV_TYPE = {"rover": mavlink.MAV_TYPE_GROUND_ROVER, "heli": mavlink.MAV_TYPE_HELICOPTER}


class CoopPlant(ctypes.Structure):
    """plant_abi.h's coop_plant."""
    _fields_ = [("version", ctypes.c_int), ("ctx", ctypes.c_void_p), ("step", ctypes.c_void_p),
                ("sense", ctypes.c_void_p), ("truth", ctypes.c_void_p)]


class CoopVehicle(ctypes.Structure):
    """plantlib.h's coop_vehicle: a plant and its sensors behind the ABI."""
    _fields_ = [("kind", ctypes.c_int), ("plant", ctypes.c_void_p), ("imu", ctypes.c_void_p),
                ("truth", ctypes.c_double * TRUTH_N)]


_vehicle_abi = clib.declare("coop_vehicle_abi", None, ctypes.POINTER(CoopVehicle), ctypes.POINTER(CoopPlant))


@dataclass
class Grant:
    """Granted co-simulation steps index .. index + steps - 1: control cycles [first_cycle, first_cycle
    + cycles), a step every step_cycles."""
    index: int
    first_cycle: int
    cycles: int
    steps: int = 1
    step_cycles: int = 1
    every_step: bool = True          # report each step's truth (else only the last step's)
    pace_s: float = 0.0              # the wall time the world paces these steps over (0: as fast as it can)


class HostedPlant:
    hosted = True           # (the autopilot runs its cycles itself: firmware_sim/cycles.py)

    def __init__(self, kind, sysid, sock, index=0, world_seed=0, spawn_ned=(0.0, 0.0, 0.0), spawn_yaw_rad=0.0,
                 noise: SensorNoise | None = None, wind=None, home=(39.6766, -104.9619, 1640.0), rate_hz=None,
                 log=print):
        self.kind, self.sysid, self.log = kind, sysid, log
        self.link = cosim.Link(sock, sysid, cosim.TO_VEHICLE)
        self.frame = LocalFrame(*home)
        seed = vehicles.vehicle_seed(world_seed, index)
        self.plant = vehicles.make_plant(kind, seed, wind or vehicles.WindSpec())
        self.sensors = vehicles.make_sensors(self.frame, world_seed, index, noise)
        self.camera = vehicles.make_camera(kind, world_seed, index)
        self.next_event_s = 0.0          # when events() next has something to do (simulated s)
        self.rate_hz = rate_hz or vehicles.DEFAULT_SENSOR_RATE_HZ[kind]
        self.period_us = cosim.step_us(self.rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.spawn = (tuple(spawn_ned), float(spawn_yaw_rad))
        self.placed = False              # a helicopter is put on its spawn surface when the decks are known
        if not isinstance(self.plant, HeliPlant):
            self.plant.reset(*self.spawn)
            self.placed = True
        self.decks = []                  # deck rows arriving for the next step (plantlib.h COOP_DECK_*)
        self.step_decks = []             # those of the step running
        self.report = []                 # frames of the grant's steps done so far
        self.step_us = None
        self.capacity_mah = vehicles.battery_capacity_ah(kind) * 1000.0
        self.reported_landed = self.reported_motor = None      # what the world was last told
        self.packers = self.link.encoder
        self.odometry = cosim.OdometryFramer(self.link.encoder)
        # The plant behind plant_abi.h: the vehicle (plant + IMU) and its function table.
        self._vehicle = CoopVehicle(KIND_CODE[kind], ctypes.cast(self.plant.c_plant(), ctypes.c_void_p),
                                    ctypes.cast(self.sensors.c_imu(), ctypes.c_void_p))
        self._abi = CoopPlant()
        _vehicle_abi(ctypes.byref(self._vehicle), ctypes.byref(self._abi))
        self.abi = ctypes.addressof(self._abi)
        self.link.send(self.packers.pack(mavlink.MAVLink_heartbeat_message, MAV_TYPE[kind],
                                         mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_STANDBY, 3))

    def fileno(self):
        return self.link.fileno()

    # --- the world's side of a step --------------------------------------------------------------------
    def receive(self):
        msgs = self.link.receive()
        if msgs is None:
            return None
        steps = []
        for msg in msgs:
            if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_ODOMETRY:
                self.decks.append(self._deck_row(msg))
            elif msg.command == cosim.COSIM_STEP:
                steps.append(self._start(msg))
        return steps

    @staticmethod
    def _deck_row(msg):
        """A UGV's deck from its pose (its geometry is the UGV plant's own, bridge/plants/ugv.py)."""
        vn, ve = msg.vx, msg.vy
        yaw = cosim.yaw_of(msg.q)
        speed = vn * math.cos(yaw) + ve * math.sin(yaw)
        return vehicles.deck_row(msg.x, msg.y, yaw, speed, msg.yawspeed)

    def _start(self, grant):
        index, step_us, steps = grant.x, grant.y, max(1, int(grant.param2))
        if step_us % self.period_us:
            raise ValueError(f"co-simulation step {step_us} us is not a whole number of {self.period_us} us cycles")
        if self.step_us is None:          # the first grant: a restarted vehicle joins the world's time late
            self._sensors_start_at(index * step_us * 1e-6)
        self.step_us = step_us
        plant = self.plant
        if isinstance(plant, HeliPlant):
            plant.set_decks(self.decks)
            if not self.placed:
                plant.reset(*self.spawn)
                self.placed = True
        if grant.param1 > 0.0:
            plant.battery_recharge(grant.param1, step_us * 1e-6)
        self.step_decks, self.decks = self.decks, []
        cycles = step_us // self.period_us
        self.report = []
        return Grant(index, index * cycles, steps * cycles, steps, cycles, grant.param3 == 0.0,
                     grant.param4 if math.isfinite(grant.param4) and grant.param4 > 0.0 else 0.0)

    def _sensors_start_at(self, now_s):
        """The GPS's and the camera's first sample at now_s, not a catch-up from time 0 (a no-op at 0)."""
        self.sensors.next_gps_s = max(self.sensors.next_gps_s, now_s)
        if self.camera is not None:
            self.camera.next_s = max(self.camera.next_s, now_s)

    def step_done(self, grant: Grant, cycle: int, controls, armed: bool):
        """A step of the grant ended with this cycle: its ground truth and what changed of the rest
        join the report (bridge/cosim.py); of a grant that wants the last step only, only that one."""
        last = cycle == grant.first_cycle + grant.cycles
        if not (grant.every_step or last):
            return
        t = self.plant.truth_array().tolist()
        index = grant.index + (cycle - grant.first_cycle) // grant.step_cycles - 1
        time_us = (index + 1) * self.step_us
        pack = self.packers.pack
        batch = b""
        once_a_second = time_us % 1_000_000 == 0 or not grant.every_step
        landed = mavlink.MAV_LANDED_STATE_ON_GROUND if t[19] else mavlink.MAV_LANDED_STATE_IN_AIR
        if landed != self.reported_landed:
            self.reported_landed = landed
            batch += pack(mavlink.MAVLink_extended_sys_state_message, mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        motor = (armed, controls[4] > 0.01 if self.kind == "heli" else any(controls[:4]))
        if motor != self.reported_motor or once_a_second:
            self.reported_motor = motor
            flags = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
            batch += pack(mavlink.MAVLink_hil_actuator_controls_message, time_us, list(controls[:16]), flags, 0)
        if once_a_second or index == 0:
            cells = [65535] * 10
            cells[0] = min(int(t[17] * 1000), 65534)
            used_mah = max(0, int(round((1.0 - t[16]) * self.capacity_mah)))
            batch += pack(mavlink.MAVLink_battery_status_message, 0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                          mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells, int(t[18] * 100), used_mah, -1,
                          int(round(t[16] * 100)), 0, mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)
        self.report.append(batch + self.odometry.of_truth(time_us, t))

    def finish(self, grant: Grant, watched=False):
        """The grant's steps are done: the report, then 'done' (and whether a GCS client watches
        the vehicle, which keeps the world's batches short: bridge/cosim.py)."""
        self.report.append(self.packers.pack(mavlink.MAVLink_command_ack_message, cosim.COSIM_STEP,
                                             mavlink.MAV_RESULT_ACCEPTED, 1 if watched else 0,
                                             grant.index + grant.steps - 1, 0, 0))
        self.link.send(b"".join(self.report))
        self.report = []

    # --- the vehicle's slower sensors ----------------------------------------------------------------------
    def events(self, now_us: int):
        """(HIL_GPS, LANDING_TARGET, BATTERY_STATUS) at now_us, None where nothing became due; None
        for all three when nothing is due at all (most cycles)."""
        now_s = now_us * 1e-6
        if now_s + 1e-9 < self.next_event_s:
            return None
        sensors, camera = self.sensors, self.camera
        gps_due = sensors.gps_due(now_s)
        camera_due = camera is not None and camera.due(now_s)
        battery_due = now_us % 1_000_000 == 0               # 1 Hz, as the world sends it
        if not (gps_due or camera_due or battery_due):
            self._plan_next_event(now_us)
            return None
        truth = self.plant.truth
        gps = target = battery = None
        if gps_due:
            fix = sensors.gps(truth, now_s)
            if fix is not None:
                gps = sensor_messages.message(sensor_messages.hil_gps(fix, now_us))
        if camera_due:
            age_s = (now_us % self.step_us) * 1e-6 if self.step_us else 0.0
            pad = vehicles.nearest_pad(self.step_decks, truth.pos_ned_m, age_s) if self.step_decks else None
            seen = camera.sample(truth, pad, now_s)
            if seen is not None:
                target = sensor_messages.message(sensor_messages.landing_target(seen, now_us))
        if battery_due:
            battery = sensor_messages.message(sensor_messages.battery_status(truth))
        self._plan_next_event(now_us)
        return gps, target, battery

    def _plan_next_event(self, now_us):
        camera = self.camera
        next_battery_s = float(now_us // 1_000_000 + 1)
        self.next_event_s = min(self.sensors.gps_next_s(), camera.next_s_due() if camera else math.inf,
                                next_battery_s)

    # --- the truth, for SITL_EST_TRUTH -----------------------------------------------------------------
    def truth_ned(self):
        return self.plant.truth_array()[0:3].tolist()

    def truth_geodetic(self):
        return self.frame.to_geodetic(*self.truth_ned())

    def close(self):
        self.link.close()


def add_arguments(parser):
    """The options of a hosted plant on the vehicle process's command line (bridge up sets them)."""
    group = parser.add_argument_group("hosted plant (--plant hosted; bridge up sets these)")
    group.add_argument("--cosim-fd", type=int, help="inherited end of the co-simulation link to the world")
    group.add_argument("--index", type=int, default=0, help="the vehicle's index in the world (seeds)")
    group.add_argument("--world-seed", type=int, default=0, help="the world's seed")
    group.add_argument("--spawn", default="0,0,0", help="N_M,E_M,YAW_DEG where the vehicle starts (local NED)")
    group.add_argument("--noise", default="default", help="sensor noise preset")
    group.add_argument("--wind", default="0,0,none", help="SPEED_M_S,DIR_FROM_DEG,TURBULENCE")
    group.add_argument("--home", default="39.6766,-104.9619,1640", help="LAT,LON,ALT_M of the world's origin")
    group.add_argument("--sensor-rate", type=float, help="control-cycle rate [Hz] (default: rover 50, heli 400)")


def from_args(args, kind, sysid, log=print):
    """The hosted plant the options describe (ValueError for a bad one)."""
    if args.cosim_fd is None:
        raise ValueError("--plant hosted needs --cosim-fd (the world's end of the link; bridge up sets it)")
    north, east, yaw_deg = (float(v) for v in args.spawn.split(","))
    speed, direction, turbulence = args.wind.split(",")
    home = tuple(float(v) for v in args.home.split(","))
    sock = socket.socket(fileno=args.cosim_fd)
    sock.setblocking(True)           # reads only when poll says so; a report is never dropped half-sent
    return HostedPlant(kind, sysid, sock, index=args.index, world_seed=args.world_seed,
                       spawn_ned=(north, east, 0.0), spawn_yaw_rad=math.radians(yaw_deg),
                       noise=SensorNoise.preset(args.noise),
                       wind=vehicles.WindSpec(float(speed), float(direction), turbulence), home=home,
                       rate_hz=args.sensor_rate, log=log)
