"""Sensor calibration: MAV_CMD_PREFLIGHT_CALIBRATION as PX4's commander runs it, on simulated time.

PX4 acknowledges the command at once and runs the calibration in its worker thread, which reports in
the STATUSTEXT language that QGroundControl and MAVSDK's calibration plugin parse (PX4's
calibration_messages.h, MAVSDK's CalibrationStatustextParser): "[cal] calibration started: 2 <type>",
"[cal] progress <n>", "[cal] calibration done: <type>", "[cal] calibration failed: <reason>",
"[cal] calibration cancelled", plus the side-by-side instructions. Here each calibration is a
generator that yields how many simulated seconds it waits before its next step (0: the next outer
cycle); Calibration.tick() resumes it from the autopilot's outer loop, so a calibration is as
deterministic as the rest of a lockstep run, and nothing is spent while none runs.

What the simulated vehicle, which nobody can pick up and turn, gets:
- gyro (param1 1): GYRO_S of samples with progress every 5 %, then done. Motion (body rate above
  MOTION_RAD_S) restarts it ("[cal] motion, retrying..") up to PX4's 20 tries. Nothing is stored: the
  estimator tracks the simulated gyro bias itself.
- level horizon (param5 2): PX4's 0.5 s windows until roll and pitch stay within 0.5 deg (50 tries), then
  the mean roll and pitch go to SENS_BOARD_X_OFF / SENS_BOARD_Y_OFF [deg] as PX4 writes them (this
  autopilot does not rotate its board by them: they are the setup page's); beyond 0.8 rad PX4's "excess
  roll angle" fails it.
- accelerometer (param5 1) and magnetometer (param2 1) need the vehicle turned onto each of its six sides
  (the magnetometer also rotated about each). PX4 SITL cannot do that either: its simulated vehicle
  rests on one side. We run PX4's side loop on the estimator's attitude, so the outcome is PX4 SITL's,
  word for word: the side the vehicle stands on is detected ("[cal] down orientation detected"); the
  accelerometer measures it, then keeps finding that side done and gives up after five tries ("[cal]
  calibration failed: timeout: no motion"); the magnetometer asks for a rotation and, after 5 x 7 s
  without 0.5 rad of it, fails ("Failed: This calibration requires rotation.", "[cal] calibration
  failed: mag"). A vehicle that does turn (a helicopter on a turning UGV's deck) gets further, as
  PX4's would. A simulated rotation sequence was rejected: it would report a calibration that measured
  nothing.
- cancel (params 1-6 all 0, PX4's test) while one runs: ACCEPTED, and "[cal] calibration cancelled" half a
  second later (see Calibration.cancel); with none running, accepted and nothing happens (PX4's "RC
  calibration ended" branch).
Refused: while armed, TEMPORARILY_REJECTED (PX4's result; PX4 adds no text, we say why); another
calibration while one runs, DENIED with PX4's "command denied during calibration: 241"; kinds this
simulator lacks (barometer, RC, RC trim, temperature, quick accelerometer) UNSUPPORTED. While one runs,
arming is refused ("Arming denied: calibrating", commands.py) and the pre-arm check reads unhealthy.
"""
import math
import time

from pymavlink.dialects.v20 import common as mavlink

C = mavlink
INFO, CRITICAL = C.MAV_SEVERITY_INFO, C.MAV_SEVERITY_CRITICAL
STARTED = "[cal] calibration started: 2 {}"       # 2: PX4's calibration protocol version
PROGRESS = "[cal] progress <{}>"
DONE = "[cal] calibration done: {}"
FAILED = "[cal] calibration failed: {}"
ORIENTATION_DETECTED = "[cal] {} orientation detected"
SIDE_DONE = "[cal] {} side done, rotate to a different side"
SIDES = ("back", "front", "left", "right", "up", "down")    # PX4's order (tail down, nose down, ...)
G = 9.80665

GYRO_S = 2.0                  # one try's sampling (PX4 averages a few hundred samples per gyro)
GYRO_TRIES = 20               # PX4's max_tries
MOTION_RAD_S = 0.1            # body rate above which the vehicle counts as moving (about 6 deg/s)
LEVEL_WINDOW_S = 0.5          # PX4's level calibration_duration
LEVEL_STILL_RAD = math.radians(0.5)   # roll/pitch spread within a window that counts as still
LEVEL_TRIES = 50
LEVEL_MAX_RAD = 0.8           # PX4: more roll or pitch is "excess ... angle"
SETTLE_S = 1.0                # PX4's rest detector: its accelerometer dispersion decays below threshold
STILL_S = {False: 1.3, True: 0.5}     # still time it then needs: normal, lenient (magnetometer)
DETECT_TIMEOUT_S = 90.0       # PX4 detect_orientation's timeout
ACCEL_SIDE_S = 3.0            # PX4 averages 750 accelerometer samples per side
MAG_SIDE_S = 7.0              # PX4: 42 s over the six sides
MAG_ROTATION_RAD = 0.5        # PX4: a gyro integral this large on any axis is "rotating"
MAG_DETECT_SIDES = 5          # PX4 waits 5 side-times for that rotation
ORIENTATION_FAILURES = 4      # PX4 gives up on the fifth failed side detection
CANCEL_NOTICE_WALL_S = 0.5    # wall clock: see Calibration.cancel
CAL_COMMAND = C.MAV_CMD_PREFLIGHT_CALIBRATION


class Calibration:
    """One calibration at a time; `busy` is the only thing the outer loop looks at when none runs."""

    def __init__(self, clock, estimator, params, say, param_changed):
        self.clock = clock
        self.est = estimator
        self.params = params
        self.say = say                        # say(text, severity): a STATUSTEXT
        self.param_changed = param_changed    # param_changed(name): PARAM_VALUE to the clients
        self.busy = False
        self.kind = None
        self._run = None
        self._due_s = -math.inf
        self._sides_done = 0

    # --- the command --------------------------------------------------------------------------------
    def command(self, p, armed):
        """MAV_CMD_PREFLIGHT_CALIBRATION with params p[0..5] (param1..6; PX4 ignores param7 here).
        Returns MAV_RESULT or (MAV_RESULT, text for a STATUSTEXT)."""
        ints = [int(v) for v in p]
        if armed:
            return C.MAV_RESULT_TEMPORARILY_REJECTED, "Calibration denied: vehicle armed"
        if self.busy:                          # PX4's calibrate_cancel_check in the running calibration
            if not any(ints):
                self.cancel()
                return C.MAV_RESULT_ACCEPTED
            self.say(f"command denied during calibration: {CAL_COMMAND}", CRITICAL)
            return C.MAV_RESULT_DENIED
        # PX4 Commander::handle_command's order of the params.
        if ints[0] == 1:
            return self.start("gyro")
        if 3 in (ints[0], ints[4]):
            return C.MAV_RESULT_UNSUPPORTED    # temperature calibration
        if ints[1] == 1:
            return self.start("mag")
        if ints[2] == 1 or ints[3] in (1, 2) or ints[4] == 4:
            return C.MAV_RESULT_UNSUPPORTED    # barometer, RC, RC trim, quick accelerometer
        if ints[4] == 1:
            return self.start("accel")
        if ints[4] == 2:
            return self.start("level")
        return C.MAV_RESULT_ACCEPTED if ints[3] == 0 else C.MAV_RESULT_UNSUPPORTED

    def start(self, kind):
        # The first step runs at the next outer cycle, after the ACK has gone out (PX4's worker thread).
        self.kind, self.busy, self._due_s, self._sides_done = kind, True, -math.inf, 0
        self._run = {"gyro": self._gyro, "mag": self._mag, "accel": self._accel, "level": self._level}[kind]()
        return C.MAV_RESULT_ACCEPTED

    def cancel(self):
        """Stop at once; say so CANCEL_NOTICE_WALL_S later, staying busy until then (PX4's worker, too, takes
        a moment to unwind). The delay is for MAVSDK: its cancel() sends the command twice and holds its
        plugin's lock until the second ACK; a "[cal]" text arriving before that ACK deadlocks its
        receive thread. Only the text, and arming (refused meanwhile, as PX4 refuses it while its worker
        unwinds), wait on that wall-clock half second."""
        if self.busy and self.kind != "cancelled":
            self._run.close()
            self.kind, self._due_s = "cancelled", -math.inf
            self._run = self._cancelled(time.monotonic() + CANCEL_NOTICE_WALL_S)

    def _cancelled(self, notice_at):
        while time.monotonic() < notice_at:
            yield 0.0
        self._critical("[cal] calibration cancelled")

    def tick(self):
        """From the outer loop while busy: resume the calibration when its wait is over."""
        now = self.clock.sim_s
        if now < self._due_s:
            return
        try:
            self._due_s = now + next(self._run)
        except StopIteration:
            self._end()

    def _end(self):
        self.busy, self.kind, self._run = False, None, None

    # --- what the calibrations read -------------------------------------------------------------------
    def _info(self, text):
        self.say(text, INFO)

    def _critical(self, text):
        self.say(text, CRITICAL)

    def _moving(self):
        return math.hypot(*self.est.omega) > MOTION_RAD_S

    def _resting_side(self):
        """PX4's detect_orientation on the specific force the attitude implies (FRD body axes): the side
        within 5 m/s^2 per axis of gravity, or None."""
        roll, pitch = self.est.euler[0], self.est.euler[1]
        force = (G * math.sin(pitch), -G * math.sin(roll) * math.cos(pitch), -G * math.cos(roll) * math.cos(pitch))
        for side, axis, sign in zip(SIDES, (0, 0, 1, 1, 2, 2), (1, -1, 1, -1, 1, -1)):
            expected = [0.0, 0.0, 0.0]
            expected[axis] = sign * G
            if all(abs(f - e) < 5.0 for f, e in zip(force, expected)):
                return side
        return None

    def _wait_s(self, seconds):
        """Wait `seconds` of simulated time, resumed every outer cycle (the caller checks as it likes)."""
        end = self.clock.sim_s + seconds
        while self.clock.sim_s < end:
            yield 0.0

    # --- gyro -------------------------------------------------------------------------------------------
    def _gyro(self):
        self._info(STARTED.format("gyro"))
        for _ in range(GYRO_TRIES + 1):
            start, reported, moved = self.clock.sim_s, 0, False
            while (elapsed := self.clock.sim_s - start) < GYRO_S:
                if self._moving():
                    moved = True
                    break
                while reported + 5 <= 100 * elapsed / GYRO_S:      # every 5 %, as PX4 reports them
                    reported += 5
                    self._info(PROGRESS.format(reported))
                yield 0.0
            if not moved:
                self._info(PROGRESS.format(100))
                yield 0.2                      # PX4 lets the preflight checks' messages through first
                self._info(DONE.format("gyro"))
                return
            self._critical("[cal] motion, retrying..")
        self._critical("[cal] ERROR: Motion during calibration")
        self._critical(FAILED.format("gyro"))

    # --- level horizon ----------------------------------------------------------------------------------
    def _level(self):
        self._info(STARTED.format("level"))
        if not self.est.attitude_ok:
            self._critical("attitude estimator not running - check system boot")
            self._critical(FAILED.format("level"))
            return
        still = False
        for _ in range(LEVEL_TRIES):
            start, reported = self.clock.sim_s, -100
            lo, hi, total, n = [math.inf] * 2, [-math.inf] * 2, [0.0, 0.0], 0
            while (elapsed := self.clock.sim_s - start) < LEVEL_WINDOW_S:
                percent = int(100 * elapsed / LEVEL_WINDOW_S)
                if percent >= reported + 20:
                    reported = percent
                    self._info(PROGRESS.format(percent))
                for i in (0, 1):
                    angle = self.est.euler[i]
                    lo[i], hi[i], total[i] = min(lo[i], angle), max(hi[i], angle), total[i] + angle
                n += 1
                yield 0.0
            if all(hi[i] - lo[i] < LEVEL_STILL_RAD for i in (0, 1)):
                still = True
                break
        self._info(PROGRESS.format(100))
        roll, pitch = total[0] / max(n, 1), total[1] / max(n, 1)
        if not still:
            self._critical("motion during calibration")
        elif abs(roll) > LEVEL_MAX_RAD:
            self._critical("excess roll angle")
        elif abs(pitch) > LEVEL_MAX_RAD:
            self._critical("excess pitch angle")
        else:
            for name, angle in (("SENS_BOARD_X_OFF", roll), ("SENS_BOARD_Y_OFF", pitch)):
                if self.params.set(name, round(math.degrees(angle), 3)) is None:
                    self.param_changed(name)
            self._info(DONE.format("level"))
            return
        self._critical(FAILED.format("level"))

    # --- accelerometer and magnetometer: PX4's calibrate_from_orientation ---------------------------------
    def _accel(self):
        self._info(STARTED.format("accel"))
        ok = yield from self._sides(self._accel_side, lenient=False)
        if ok:
            self._info(DONE.format("accel"))
        else:
            self._critical(FAILED.format("accel"))

    def _mag(self):
        self._info(STARTED.format("mag"))
        ok = yield from self._sides(self._mag_side, lenient=True)
        if ok:
            self._info(PROGRESS.format(100))
            self._info(DONE.format("mag"))
        else:
            self._critical(FAILED.format("mag"))

    def _sides(self, worker, lenient):
        """Detect the side the vehicle rests on, run `worker` on each new one; True once all six are done."""
        done, failures = set(), 0
        while len(done) < len(SIDES):
            if failures > ORIENTATION_FAILURES:
                self._critical(FAILED.format("timeout: no motion"))
                return False
            self._info("[cal] pending: " + " ".join(s for s in SIDES if s not in done))
            self._info("[cal] hold vehicle still on a pending side")
            side = yield from self._detect_side(lenient)
            if side is None:
                failures += 1
                self._info("[cal] detected motion, hold still...")
                continue
            if side in done:
                failures += 1
                self._info(f"[cal] {side} side already completed")
                continue
            for _ in range(2):                 # PX4 says it twice (QGC sometimes missed the first)
                self._info(ORIENTATION_DETECTED.format(side))
            failures = 0
            ok = yield from worker(side)
            if not ok:
                return False
            for _ in range(2):
                self._info(SIDE_DONE.format(side))
            done.add(side)
            yield 0.2
        return True

    def _detect_side(self, lenient):
        """PX4's rest detector: still for STILL_S after its filter settles, then the side (None: motion
        never stopped, or no side within tolerance)."""
        start = self.clock.sim_s
        settled_at, still_since = start + SETTLE_S, None
        while self.clock.sim_s - start < DETECT_TIMEOUT_S:
            now = self.clock.sim_s
            if self._moving():
                if still_since is not None:
                    self._info("[cal] detected motion, hold still...")
                still_since, settled_at = None, now + SETTLE_S
            elif now >= settled_at:
                if still_since is None:
                    self._info("[cal] detected rest position, hold still...")
                    still_since = now
                elif now - still_since >= STILL_S[lenient]:
                    side = self._resting_side()
                    if side is None:
                        self._critical("ERROR: invalid orientation")
                    return side
            yield 0.0
        self._critical("[cal] calibration failed: reading sensor")
        return None

    def _accel_side(self, side):
        self._info(f"[cal] Hold still, measuring {side} side")
        total, n = [0.0, 0.0, 0.0], 0
        for _ in self._wait_s(ACCEL_SIDE_S):
            for i in range(3):
                total[i] += float(self.est.sample[i])
            n += 1
            yield 0.0
        mean = [t / max(n, 1) for t in total]
        self._info(f"[cal] {side} side result: [{mean[0]:.4f} {mean[1]:.4f} {mean[2]:.4f}]")
        self._sides_done += 1
        self._info(PROGRESS.format(17 * self._sides_done))
        return True

    def _mag_side(self, side):
        self._info("[cal] Rotate vehicle around the detected orientation")
        self._info(f"[cal] Continue rotation for {side} {MAG_SIDE_S:.1f} s")
        turned, last = [0.0, 0.0, 0.0], self.clock.sim_s
        deadline = last + MAG_DETECT_SIDES * MAG_SIDE_S
        while max(abs(a) for a in turned) < MAG_ROTATION_RAD:
            now = self.clock.sim_s
            if now > deadline:
                self._critical("Failed: This calibration requires rotation.")
                return False
            rates = self.est.omega
            turned = [a + r * (now - last) for a, r in zip(turned, rates)]
            last = now
            yield 0.0
        start, reported = self.clock.sim_s, 0
        for _ in self._wait_s(MAG_SIDE_S):
            percent = int(100 * self._sides_done / 6 + (100 // 6) * (self.clock.sim_s - start) / MAG_SIDE_S)
            if percent - reported > 3:
                reported = percent
                self._info(f"[cal] {side} side calibration: progress <{percent}>")
            yield 0.0
        self._info(SIDE_DONE.format(side))
        self._sides_done += 1
        self._info(PROGRESS.format(100 * self._sides_done // 6))
        return True
