"""The world: the coordinator of what vehicles share (DESIGN 1, 3): the simulated clock and its pacing,
the decks a helicopter stands on and is carried by, charging on a deck, the landing camera's view of
the deck, ground truth and its recording.

Two kinds of vehicle:
  hosted    the internal plant runs inside the vehicle's autopilot process (bridge/hosted.py); the
            world meets it once per co-simulation step (bridge/cosim.py, 50 Hz by default): the
            decks it may touch and a grant out, its ground truth back.
  simulator the world steps the plant itself and serves the PX4 simulator MAVLink API over TCP
            4560+i (bridge/simulator_link.py): X-Plane, or the internal plant with
            `--plant-link mavlink`. It exchanges HIL_SENSOR / HIL_ACTUATOR_CONTROLS every control
            cycle (400 Hz for a helicopter, 50 Hz for a rover).

One world step is the shortest simulator-link period (or the co-simulation step when every vehicle is
hosted); a plant that `substeps` splits the step into its own physics steps. The world advances only
when every simulator-link autopilot has answered its last HIL_SENSOR and, at each co-simulation step,
every hosted vehicle has reported the last one: lockstep, deterministic for a seed.
"""
import math
import select
import time
from dataclasses import dataclass

from geodesy import LocalFrame

from . import cosim, vehicles
from .plants.heli import HeliPlant
from .plants.ugv import UgvPlant
from .sensors import SensorNoise
from .simulator_link import SimulatorLinkSlot
from .vehicles import CHARGER_POWER_W, DEFAULT_SENSOR_RATE_HZ, WindSpec  # noqa: F401 (WindSpec: bring-up's)

PHYSICS_RATE_HZ = 400          # the world's fastest base step; each plant steps at its own divisor of it
REPLY_TIMEOUT_S = 5.0   # wall time an autopilot may take to answer before it leaves lockstep
DECK_RANGE_M = 50.0     # a helicopter is told of the decks within this distance
DOCKED_HEIGHT_M = 0.3   # a helicopter this close to a deck's top, on it, with its motor off, charges
# Hosted vehicles that share nothing (no helicopter near a deck) are granted several co-simulation
# steps at once: as many as BATCH_WALL_S of wall time holds at the speed-up (BATCH_WATCHED_WALL_S
# while a GCS client watches one of them: its telemetry comes in a burst a batch), at most
# BATCH_MAX, and no more than a helicopter and a UGV closing in at MAX_CLOSING_M_S take to come
# within DECK_RANGE_M. One exchange for many steps: each vehicle runs the same cycles on the same
# inputs either way, and an exchange costs far more than its bytes (each wake-up of a process finds
# its caches cold: at --speedup 1 a step on its own costs about four batched ones).
BATCH_MAX = 100
BATCH_WALL_S = 1.0
BATCH_WATCHED_WALL_S = 0.05
MAX_CLOSING_M_S = 30.0  # a helicopter's and a UGV's speeds together, with room to spare
GRID_CELL_M = DECK_RANGE_M   # UGVs are found by grid cell (World._rovers_near)

@dataclass
class VehicleSpec:
    kind: str                    # "rover" or "heli"
    port: int                    # the PX4 simulator link's TCP port (simulator-link vehicles)
    spawn_ned_m: tuple = (0.0, 0.0, 0.0)
    spawn_yaw_rad: float = 0.0
    sensor_rate_hz: float | None = None      # None: the vehicle's default (DEFAULT_SENSOR_RATE_HZ)
    plant: object = None                     # a plant to hold instead of the internal one (an XPlanePlant)
    hosted: bool = False                     # the plant runs in the vehicle's process (co-simulation)
    sysid: int = 0


class World:
    def __init__(self, specs, home=(39.6766, -104.9619, 1640.0), seed=0, speedup=1.0,
                 bind_host="127.0.0.1", noise: SensorNoise | None = None, log=print, wind: WindSpec | None = None,
                 cosim_rate_hz=cosim.DEFAULT_RATE_HZ):
        self.home = home
        self.frame = LocalFrame(*home)
        self.speedup = speedup            # float factor, or math.inf for as fast as possible
        self.time_s = 0.0
        self.step_count = 0
        self.log = log
        # poll(2) directly: at 400 Hz the selectors module's bookkeeping costs more than the wait itself.
        self.poller = select.poll()
        self.watched = {}                 # fd -> callable() when it is readable
        self.slots = []
        self.observers = []               # callables(world) after each world step
        self.tap = None                   # callable(vehicle_index, "in" | "out", raw bytes): plant-link copy
        self.vehicle_ends = {}            # index -> the vehicle's end of a hosted vehicle's link
        self.real_time_factor = None      # simulated per wall second over the last run()
        self.tap_at_s = None              # while a hosted vehicle's packet is tapped: its stamp (cosim.py)
        wind = wind or WindSpec()
        simulated = [s for s in specs if not s.hosted]
        plants = {i: spec.plant or vehicles.make_plant(spec.kind, vehicles.vehicle_seed(seed, i), wind)
                  for i, spec in enumerate(specs) if not spec.hosted}
        if math.isinf(speedup) and any(getattr(p, "free_running", False) for p in plants.values()):
            raise ValueError("a free-running plant (X-Plane) needs a finite speed-up, not max")
        self.cosim_step_us = cosim.step_us(cosim_rate_hz)
        # The base step is the fastest simulator-link exchange, or the rate of a plant that cannot
        # split a longer step itself; with hosted vehicles only, the co-simulation step.
        rates = [s.sensor_rate_hz or DEFAULT_SENSOR_RATE_HZ[s.kind] for s in simulated]
        rates += [p.rate_hz for p in plants.values() if not getattr(p, "substeps", False)]
        self.rate_hz = max(rates) if rates else 1e6 / self.cosim_step_us
        self.dt = 1.0 / self.rate_hz
        self.cosim_steps = max(1, round(self.cosim_step_us * 1e-6 * self.rate_hz))   # world steps per co-sim step
        if abs(self.cosim_steps * self.dt * 1e6 - self.cosim_step_us) > 0.5:
            raise ValueError(f"co-simulation step {self.cosim_step_us} us is not a whole number of "
                             f"world steps of {self.dt * 1e6:.0f} us")
        self.poll_every_steps = max(1, round(0.04 * self.rate_hz))
        self.battery_period_steps = max(1, round(self.rate_hz))      # BATTERY_STATUS at 1 Hz
        for i, spec in enumerate(specs):
            if spec.hosted:
                world_end, self.vehicle_ends[i] = cosim.socket_pair()
                slot = cosim.CosimSlot(self, i, spec, world_end)
                self.watch(world_end, slot.read)
            else:
                rate_hz = spec.sensor_rate_hz or DEFAULT_SENSOR_RATE_HZ[spec.kind]
                slot = SimulatorLinkSlot(self, i, spec, plants[i], vehicles.make_sensors(self.frame, seed, i, noise),
                                         vehicles.make_camera(spec.kind, seed, i),
                                         max(1, round(self.rate_hz / rate_hz)), bind_host)
                self.watch(slot.server, slot.accept)
            self.slots.append(slot)
        self.simulated = [s for s in self.slots if not s.hosted]
        self.hosted = [s for s in self.slots if s.hosted]
        self.of_kind = {kind: [s for s in self.slots if s.spec.kind == kind] for kind in ("rover", "heli")}
        self.rovers = self.of_kind["rover"]
        self._grids = {}                  # kind -> (step_count, {grid cell: [slot]})
        # Decks first: a helicopter is placed at rest on whatever is below its spawn point.
        for slot in sorted(self.simulated, key=lambda s: isinstance(s.plant, HeliPlant)):
            spec = slot.spec
            if isinstance(slot.plant, HeliPlant):
                slot.plant.set_decks(self._deck_rows(exclude=slot.index, near=spec.spawn_ned_m))
            slot.plant.reset(spec.spawn_ned_m, spec.spawn_yaw_rad)

    @property
    def tap_time_s(self):
        """The simulated time a recorded plant-link packet is stamped with: now, or for a hosted
        vehicle's report, the end of the steps it reports."""
        return self.time_s if self.tap_at_s is None else self.tap_at_s

    # --- what vehicles share --------------------------------------------------------------------
    def _deck_rows(self, exclude=None, near=None):
        """Deck rows (plantlib.h COOP_DECK_*) of the UGVs now, within DECK_RANGE_M of `near`."""
        rows = []
        for slot in (self.rovers if near is None else self._rovers_near(near, DECK_RANGE_M)):
            if slot.index == exclude:
                continue
            row = self._deck_row_of(slot)
            if row is not None and (near is None or math.hypot(row[0] - near[0], row[1] - near[1]) < DECK_RANGE_M):
                rows.append(row)
        return rows

    def _rovers_near(self, pos, radius_m):
        return self._near_of("rover", pos, radius_m)

    def _near_of(self, kind, pos, radius_m):
        """The vehicles of a kind that may be within radius_m of pos (north, east), in vehicle order:
        those in the grid cells the circle touches (a superset; callers measure). The grid of their
        positions is built once a world step, so that many helicopters among many UGVs cost no N x M."""
        of_kind = self.of_kind[kind]
        if len(of_kind) <= 8:
            return of_kind                          # a grid would cost more than it saves
        built = self._grids.get(kind)
        if built is None or built[0] != self.step_count:
            grid = {}
            for slot in of_kind:
                p = slot.truth.pos_ned_m
                grid.setdefault((int(p[0] // GRID_CELL_M), int(p[1] // GRID_CELL_M)), []).append(slot)
            built = self._grids[kind] = (self.step_count, grid)
        grid = built[1]
        reach = int(radius_m // GRID_CELL_M) + 1
        i0, j0 = int(pos[0] // GRID_CELL_M), int(pos[1] // GRID_CELL_M)
        found = []
        for i in range(i0 - reach, i0 + reach + 1):
            for j in range(j0 - reach, j0 + reach + 1):
                cell = grid.get((i, j))
                if cell:
                    found.extend(cell)
        if len(found) > 1:
            found.sort(key=lambda slot: slot.index)
        return found

    @staticmethod
    def _deck_row_of(slot):
        if not slot.hosted:
            return slot.plant.deck_row() if isinstance(slot.plant, UgvPlant) else None
        pose = slot.pose
        if pose is None:
            spawn = slot.spec.spawn_ned_m
            return vehicles.deck_row(spawn[0], spawn[1], slot.spec.spawn_yaw_rad, 0.0, 0.0)
        yaw = cosim.yaw_of(pose.quat)
        return vehicles.deck_row(pose.pos[0], pose.pos[1], yaw,
                                 pose.vel[0] * math.cos(yaw) + pose.vel[1] * math.sin(yaw), pose.rates[2])

    def pad_near(self, pos_ned):
        """Centre of the deck nearest to pos_ned (the landing camera's target), or None."""
        rows = self._deck_rows(near=pos_ned)
        return vehicles.nearest_pad(rows, pos_ned) if rows else None

    def surface_at(self, north_m, east_m):
        """The deck top (down) under (north, east), or None over open ground."""
        for row in self._deck_rows(near=(north_m, east_m)):
            yaw, offset = row[2], row[8]
            dn, de = north_m - row[0], east_m - row[1]
            along = dn * math.cos(yaw) + de * math.sin(yaw) - offset
            across = -dn * math.sin(yaw) + de * math.cos(yaw)
            if abs(along) <= row[6] and abs(across) <= row[7]:
                return -row[5]
        return None

    def _docked(self, truth, throttle, on_ground) -> bool:
        """A helicopter parked on a deck with its motor off: it charges from the deck."""
        if not on_ground or throttle > 0.01:
            return False
        deck = self.surface_at(truth.pos_ned_m[0], truth.pos_ned_m[1])
        return deck is not None and abs(truth.pos_ned_m[2] - deck) < DOCKED_HEIGHT_M

    # --- connections ------------------------------------------------------------------------
    def watch(self, sock, on_readable):
        self.poller.register(sock.fileno(), select.POLLIN)
        self.watched[sock.fileno()] = on_readable

    def unwatch(self, sock):
        fd = sock.fileno()
        if fd >= 0 and self.watched.pop(fd, None) is not None:
            self.poller.unregister(fd)

    def _poll(self, timeout_s):
        for fd, _ in self.poller.poll(timeout_s * 1000.0):
            on_readable = self.watched.get(fd)
            if on_readable is not None:
                on_readable()

    def all_connected(self) -> bool:
        return all(s.ready for s in self.slots)

    def wait_for_autopilots(self, timeout_s=None):
        """Block until every vehicle has an autopilot connected (sim time does not run meanwhile)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.all_connected():
            if deadline is not None and time.monotonic() > deadline:
                missing = [s.label for s in self.slots if not s.ready]
                raise TimeoutError(f"autopilots did not connect: {', '.join(missing)}")
            self._poll(0.2)

    # --- supervision: a vehicle's process replaced (bridge up) ---------------------------------------
    def relink(self, index):
        """Vehicle `index`'s process has gone and another takes its place. A hosted vehicle is held
        still meanwhile (cosim.py): returns the new link's vehicle end, to hand to the new process.
        On the simulator link the world's plant steps on with its motors off and the new process
        connects to the same port: returns None."""
        slot = self.slots[index]
        if not slot.hosted:
            slot.drop()
            return None
        return slot.relink()

    def has_run(self, index) -> bool:
        """Whether vehicle index's autopilot (since its last relink) has answered a step: it is up,
        past its start-up (a hosted plant says hello before the autopilot binds its ports)."""
        slot = self.slots[index]
        return slot.answered if slot.hosted else slot.replies > 0

    def resume_pose(self, index):
        """(north, east, down) [m] and yaw [rad] the vehicle last stood at: where a new process
        starts its plant (at rest; a helicopter on the surface below)."""
        slot = self.slots[index]
        t = slot.truth
        return tuple(t.pos_ned_m), cosim.yaw_of(t.quat_wxyz)

    # --- lockstep -----------------------------------------------------------------------------
    def _await(self, waiting, still=lambda s: s.waiting()):
        """Until no slot of `waiting` is still(slot) (default: it has answered), or it left lockstep
        after REPLY_TIMEOUT_S."""
        waiting = [s for s in waiting if still(s)]
        last = time.monotonic()
        while waiting:
            self._poll(0.5)
            waiting = [s for s in waiting if still(s)]
            if not waiting:
                return
            now = time.monotonic()
            if now - last > 1.0:
                # The world itself was suspended (SIGSTOP, a debugger): not the autopilots' delay.
                for s in waiting:
                    s.asked_at_wall += now - last - 0.5
            last = now
            for s in waiting:
                if still(s) and now - s.asked_at_wall > REPLY_TIMEOUT_S:
                    self.log(f"[world] {s.label}: no answer for {REPLY_TIMEOUT_S:.0f}s, "
                             "leaving it out of lockstep until it answers")
                    s.stop_waiting()

    def _grant_hosted(self):
        """The start of a co-simulation step (beside vehicles on the simulator link): each hosted
        vehicle gets the decks near it and a grant of the one step."""
        index = self.step_count // self.cosim_steps
        every_step = bool(self.observers)
        deck_frames = {}
        for slot in self.hosted:
            if not slot.gone and slot.ready:
                decks, charge = self._shared_with(slot, index * self.cosim_step_us, deck_frames)
                slot.grant(index, self.cosim_step_us, decks, charge, 1, every_step)

    def _grant_idle(self, max_steps):
        """Every hosted vehicle that has run the steps it was granted gets its next ones: as many as
        it may run on its own (see BATCH_MAX), with the decks near a helicopter. The truth of every
        step is asked for while an observer (truth log, recording) reads it."""
        index = self.step_count
        now_us = index * self.cosim_step_us
        every_step = bool(self.observers)
        deck_frames = {}
        for slot in self.hosted:
            if slot.gone or not slot.ready or slot.granted_to > index:
                continue
            decks, charge = self._shared_with(slot, now_us, deck_frames)
            steps = self._batch(slot, max_steps)
            pace_s = steps * self.cosim_step_us * 1e-6 / self.speedup if math.isfinite(self.speedup) else 0.0
            slot.grant(index, self.cosim_step_us, decks, charge, steps, every_step, pace_s)

    def _shared_with(self, slot, now_us, deck_frames):
        """(the decks near a helicopter as ODOMETRY frames, the charging power it gets) at now_us.
        A UGV still running a batch is not at now_us, but it is out of deck range by construction."""
        if slot.kind != "heli":
            return b"", 0.0
        decks = b"".join(self._deck_frame(other, deck_frames)
                         for other in self._rovers_near(slot.truth.pos_ned_m, DECK_RANGE_M)
                         if other.known_us == now_us and self._near(other, slot))
        docked = self._docked(slot.truth, slot.controls[4], slot.on_ground)
        return decks, CHARGER_POWER_W if docked else 0.0

    def _batch(self, slot, max_steps):
        """How many co-simulation steps to grant a hosted vehicle at once (see BATCH_MAX)."""
        if math.isinf(self.speedup):
            steps = BATCH_MAX
        else:
            wall_s = BATCH_WATCHED_WALL_S if slot.watched else BATCH_WALL_S
            steps = min(BATCH_MAX, max(1, int(self.speedup * wall_s / (self.cosim_step_us * 1e-6))))
        if max_steps is not None:
            steps = max(1, min(steps, max_steps))
        if steps > 1:
            steps = min(steps, self._steps_apart(slot))
        return steps

    def _steps_apart(self, slot) -> int:
        """Co-simulation steps before `slot` could come within DECK_RANGE_M of a vehicle it shares with
        (a helicopter, a UGV), closing in at MAX_CLOSING_M_S from where each was last reported (1
        when one is that near already: they exchange the deck step by step)."""
        other_kind = {"heli": "rover", "rover": "heli"}.get(slot.kind)
        if other_kind is None or not self.of_kind[other_kind]:
            return BATCH_MAX
        step_s = self.cosim_step_us * 1e-6
        now_s = self.step_count * step_s
        batch_m = BATCH_MAX * MAX_CLOSING_M_S * step_s
        horizon_m = DECK_RANGE_M + 2 * batch_m           # a report is at most a batch old; farther: BATCH_MAX
        p = slot.truth.pos_ned_m
        room_m = horizon_m
        for other in self._near_of(other_kind, p, horizon_m):
            q = other.truth.pos_ned_m
            stale_s = now_s - other.known_us * 1e-6
            room_m = min(room_m, math.hypot(p[0] - q[0], p[1] - q[1]) - MAX_CLOSING_M_S * stale_s)
        return max(1, min(BATCH_MAX, int((room_m - DECK_RANGE_M) / (MAX_CLOSING_M_S * step_s))))

    def _deck_frame(self, rover, cache):
        """A UGV's deck as ODOMETRY under its system id (encoded once a step)."""
        frame = cache.get(rover.index)
        if frame is None:
            if rover.hosted:
                frame = rover.deck_framer()(rover.pose or self._spawn_pose(rover))
            else:
                frame = rover.deck_framer()(self._pose_of_plant(rover))
            cache[rover.index] = frame
        return frame

    def _pose_of_plant(self, slot):
        t = slot.plant.truth
        return cosim.Pose(int(round(self.time_s * 1e6)), t.pos_ned_m, t.vel_ned_m_s, t.quat_wxyz, t.omega_body_rad_s)

    def _spawn_pose(self, slot):
        yaw = slot.spec.spawn_yaw_rad
        return cosim.Pose(0, tuple(slot.spec.spawn_ned_m), (0.0, 0.0, 0.0),
                          (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), (0.0, 0.0, 0.0))

    @staticmethod
    def _near(rover, heli) -> bool:
        a, b = rover.truth.pos_ned_m, heli.truth.pos_ned_m
        return math.hypot(a[0] - b[0], a[1] - b[1]) < DECK_RANGE_M

    def step(self, max_steps=None):
        """Advance the world in lockstep with every autopilot: one world step, or with hosted
        vehicles only, one batch of co-simulation steps (at most max_steps)."""
        if not self.simulated:
            self._step_hosted(max_steps)
            return
        if self.step_count % self.poll_every_steps == 0:
            self._poll(0)         # accept connections and notice hang-ups at least every 40 ms
        if self.hosted and self.step_count % self.cosim_steps == 0:
            self._grant_hosted()
        asked = []
        for slot in self.simulated:
            if slot.due(self.step_count):
                slot.send_sensors()
                asked.append(slot)
        if asked:
            self._await(asked)
        for slot in self.simulated:
            if self.step_count % slot.plant_period_steps == 0:
                self._step_plant(slot)
        self.step_count += 1
        self.time_s = self.step_count * self.dt
        if self.hosted and self.step_count % self.cosim_steps == 0:
            self._await([s for s in self.hosted if s.waiting()])
            for slot in self.hosted:
                slot.apply(self.step_count // self.cosim_steps * self.cosim_step_us)
        for observer in self.observers:
            observer(self)

    def _step_hosted(self, max_steps):
        """Every vehicle hosted: grant each idle vehicle its next steps, advance to the end of the
        earliest grant (waiting for what the world needs of the others: the reports of the steps it
        goes through while an observer reads them), then go through the steps one by one (each
        vehicle's reported state of it, the observers)."""
        self._poll(0)
        self._grant_idle(max_steps)
        running = [s for s in self.hosted if not s.gone and s.ready]
        target = min((s.granted_to for s in running), default=self.step_count + 1)
        target_us = target * self.cosim_step_us
        observers = self.observers
        if observers:
            self._await([s for s in running if s.waiting()],
                        lambda s: s.waiting() and (s.granted_to == target or s.reported_us < target_us))
        else:
            self._await([s for s in running if s.granted_to == target and s.waiting()])
        for _ in range(target - self.step_count if observers else 1):
            self.step_count = self.step_count + 1 if observers else target
            self.time_s = self.step_count * self.dt
            time_us = self.step_count * self.cosim_step_us
            for slot in self.hosted:
                slot.apply(time_us)
            for observer in observers:
                observer(self)

    def _step_plant(self, slot):
        plant = slot.plant
        dt = self.dt * slot.plant_period_steps
        if isinstance(plant, HeliPlant):
            plant.set_decks(self._deck_rows(exclude=slot.index, near=plant.truth.pos_ned_m))
        plant.step(slot.controls, dt)
        if isinstance(plant, HeliPlant) and self._docked(plant.truth, slot.controls[4], plant.truth.on_ground):
            plant.battery_recharge(CHARGER_POWER_W, dt)

    def run(self, duration_s=None, should_stop=lambda: False, progress_every_s=None):
        """Step until should_stop() or for duration_s of simulated time, paced at the speed-up."""
        wall_start = time.monotonic()
        sim_start = self.time_s
        pace_wall, pace_sim = wall_start, sim_start
        next_progress = sim_start + (progress_every_s or math.inf)
        while not should_stop():
            left = None
            if duration_s is not None:
                left = round((duration_s - (self.time_s - sim_start)) / self.dt)
                if left <= 0:
                    break
            self.step(left)
            if math.isfinite(self.speedup):
                ahead = (self.time_s - pace_sim) / self.speedup - (time.monotonic() - pace_wall)
                if ahead > 0.002:
                    self._poll(ahead)      # sleep, but keep accepting connections
                elif ahead < -1.0:
                    # More than a second behind (a stall, a suspended process): pace from here on
                    # instead of racing to catch up (the duration still counts from the start).
                    pace_wall, pace_sim = time.monotonic(), self.time_s
            if self.time_s >= next_progress:
                next_progress += progress_every_s
                rtf = (self.time_s - sim_start) / max(time.monotonic() - wall_start, 1e-9)
                self.log(f"[world] t={self.time_s:7.1f}s  real-time factor {rtf:5.1f}x")
        self.real_time_factor = (self.time_s - sim_start) / max(time.monotonic() - wall_start, 1e-9)
        return self.real_time_factor

    def close(self):
        for slot in self.slots:
            slot.close()
        for sock in self.vehicle_ends.values():
            sock.close()
