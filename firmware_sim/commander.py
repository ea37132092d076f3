"""Commander: arming with pre-arm checks, mode changes with their preconditions, home, failsafes.

Each refusal returns a reason, which the caller sends as a STATUSTEXT next to the DENIED ack.
The failsafes are PX4's, with its parameters and action numbers (README "Failsafes"); each says
what happened in a STATUSTEXT, and the vehicle state names the cause while its action is in force.
Timeouts on a peer that runs on the wall clock (offboard, GCS, joystick) are in wall time; the
rest in simulated time.
"""
import math

from pymavlink.dialects.v20 import common as mavlink

from . import modes
from .geofence import Geofence
from .state import Home

FORCE_ARM_MAGIC = (21196, 2989)   # MAVSDK's and QGC's force values
OFFBOARD_ENTRY_MAX_AGE_S = 0.5    # a setpoint must be this fresh to enter OFFBOARD (wall clock)
HOME_ALT_MIN_M, HOME_ALT_MAX_M = -1000.0, 10000.0     # a home outside: a typo or an attack, refused
BATTERY_FAULT_REMAINING = 0.12     # what an injected wrong battery monitor reads (SYS_FAIL_BAT_LVL 0)

# Failsafe actions in PX4's order of severity: a failsafe never replaces a more severe one in force.
SEVERITY = {"warn": 0, "sticks": 1, "hold": 1, "return": 2, "land": 3, "disarm": 4, "terminate": 5}
ACTION_MODES = {"sticks": "POSCTL", "hold": "AUTO.LOITER", "return": "AUTO.RTL", "land": "AUTO.LAND"}
ACTION_TEXT = {"warn": "warning only", "disarm": "disarming", "terminate": "flight termination (motors off)"}
# PX4's action numbers of each failsafe's parameter.
OFFBOARD_LOSS_ACTIONS = {0: "position", 1: "position", 2: "position", 3: "return", 4: "land", 5: "hold",
                         6: "terminate", 7: "disarm"}                                     # COM_OBL_RC_ACT
DATALINK_LOSS_ACTIONS = {1: "hold", 2: "return", 3: "land", 5: "terminate", 6: "disarm"}    # NAV_DLL_ACT
RC_LOSS_ACTIONS = {1: "hold", 2: "return", 3: "land", 5: "terminate", 6: "disarm"}          # NAV_RCL_ACT
RCL_HOLD_NO_FAILSAFE = 7
GEOFENCE_ACTIONS = {1: "warn", 2: "hold", 3: "return", 4: "terminate", 5: "land"}           # GF_ACTION
BATTERY_ACTIONS = {0: ("warn", "warn"), 1: ("return", "return"), 2: ("land", "land"),       # COM_LOW_BAT_ACT:
                   3: ("return", "land")}                                                 # (critical, emergency)
BATTERY_LEVELS = (None, "low", "critical", "emergency")
MANUAL_MODES = ("MANUAL", "POSCTL")        # where the sticks (MANUAL_CONTROL) fly the vehicle
DEG = math.pi / 180.0


class Commander:
    def __init__(self, state, estimator, params, navigator, missions, clock, events, allowed_modes):
        self.state = state
        self.est = estimator
        self.p = params.values      # the live dict: plain lookups on the hot path
        self.nav = navigator
        self.missions = missions
        self.clock = clock
        self.events = events
        self.allowed_modes = allowed_modes
        self.offboard_last_wall = -math.inf
        self.gcs_last_wall = None
        self.manual_last_wall = None       # the last MANUAL_CONTROL (None: never used)
        self.geofence = Geofence(state, estimator, self.p, missions)
        estimator.on_event = events.statustext     # GPS fixes rejected by the innovation check, resets
        self.battery_level = 0             # 0 ok, 1 low, 2 critical, 3 emergency (the highest this flight)
        self.lost = dict.fromkeys(("offboard", "datalink", "rc", "position", "geofence"), False)
        self.failsafe_severity = -1        # SEVERITY of the action in force (with state.failsafe)
        self.tilt_since = {"roll": None, "pitch": None}

    # --- checks ---------------------------------------------------------------------------------
    def prearm_failure(self):
        """Why the vehicle cannot arm right now, or None."""
        s, e = self.state, self.est
        if s.failsafe == "terminated":
            return "flight terminated (restart the autopilot)"
        if not s.plant_ok:
            return "no simulator connection (plant link down)"
        if not e.attitude_ok:
            return "attitude estimate not ready"
        if not self.p["COM_ARM_WO_GPS"]:
            if s.gps_failure or not e.gps_fix:
                return "no GPS fix"
            if not e.position_ok:
                return f"horizontal position accuracy {e.eph_m:.1f} m above COM_POS_FS_EPH"
        if s.battery_remaining < self.p["BAT_CRIT_THR"]:
            return f"battery critical ({s.battery_remaining * 100:.0f}%)"
        if s.mode == "AUTO.MISSION" and not self.missions.mission:
            return "mission mode without a mission"
        if self.p["GF_ACTION"] and self._outside_uploaded_fence():
            return "vehicle outside the geofence"
        return None

    def _outside_uploaded_fence(self):
        self.geofence.check(self.clock.sim_s)
        return self.geofence.outside_uploaded

    # --- arming ---------------------------------------------------------------------------------
    def arm(self, force=False):
        if self.state.armed:
            return None
        reason = None if force else self.prearm_failure()
        if reason:
            return f"Arming denied: {reason}"
        self.state.armed = True
        self.lost = dict.fromkeys(self.lost, False)     # each flight's failsafes start clean
        self.battery_level = 0
        self._set_home_here()
        self.nav.armed_changed(True)
        self.events.arming_changed()
        return None

    def disarm(self, force=False):
        if not self.state.armed:
            return None
        if not force and self.state.landed_state not in (mavlink.MAV_LANDED_STATE_ON_GROUND,
                                                          mavlink.MAV_LANDED_STATE_UNDEFINED):
            return "Disarming denied: not landed"
        self.state.armed = False
        if self.state.failsafe != "terminated":
            self.state.failsafe = None            # disarmed: the next flight starts clean (a termination stays)
        self.nav.armed_changed(False)
        self.events.arming_changed()
        return None

    # --- modes ----------------------------------------------------------------------------------
    def set_mode(self, name):
        """Switch mode; returns None or the reason for refusing."""
        if name is None or name not in self.allowed_modes:
            return f"Mode change denied: {name or 'unknown mode'} not available on this vehicle"
        if name == self.state.mode:
            self.nav.mode_reselected(name)
            return None
        needs_position = name not in ("MANUAL",)
        if needs_position and not self.est.position_ok:
            return f"Mode change denied: {name} needs a position estimate"
        if name == "AUTO.MISSION" and not self.missions.mission:
            return "Mode change denied: no mission uploaded"
        if name == "OFFBOARD" and self.clock.wall() - self.offboard_last_wall > OFFBOARD_ENTRY_MAX_AGE_S:
            return "Mode change denied: OFFBOARD needs setpoints streaming first"
        old = self.state.mode
        self.state.mode = name
        if self.state.failsafe != "terminated":
            self.state.failsafe = None            # the pilot took over
        self.nav.mode_changed(old, name)
        self.events.mode_changed()
        return None

    def set_mode_px4(self, main, sub):
        return self.set_mode(modes.decode(int(main), int(sub)))

    # --- home -----------------------------------------------------------------------------------
    def _set_home_here(self):
        geo = self.est.geodetic()
        if geo is None:
            return
        self.state.home = Home(geo[0], geo[1], geo[2], tuple(self.est.pos))
        self.events.home_changed()

    def ensure_home(self):
        if self.state.home is None and self.est.position_ok:
            self._set_home_here()

    def set_home(self, lat_deg, lon_deg, alt_m):
        if self.est.frame is None:
            return "Set home denied: no position estimate"
        if not (-90 <= lat_deg <= 90 and -180 <= lon_deg <= 180 and math.isfinite(alt_m)):
            return "Set home denied: invalid coordinates"
        if not HOME_ALT_MIN_M <= alt_m <= HOME_ALT_MAX_M:
            return f"Set home denied: altitude {alt_m:.0f} m outside {HOME_ALT_MIN_M:.0f} .. {HOME_ALT_MAX_M:.0f} m AMSL"
        ned = tuple(self.est.frame.to_ned(lat_deg, lon_deg, alt_m))
        self.state.home = Home(lat_deg, lon_deg, alt_m, ned)
        self.events.home_changed()
        return None

    def set_home_here(self):
        if self.est.geodetic() is None:
            return "Set home denied: no position estimate"
        self._set_home_here()
        return None


    # --- failsafes (checked every outer cycle while armed) ------------------------------------------
    def check_failsafes(self):
        if not self.state.armed:
            return
        now = self.clock.wall()
        self._offboard_loss(now)
        self._datalink_loss(now)
        self._manual_control_loss(now)
        self._position_failsafe()
        self._battery_failsafe()
        self._geofence_failsafe()
        self._failure_detector()

    def _offboard_loss(self, now):
        fresh = now - self.offboard_last_wall <= self.p["COM_OF_LOSS_T"]
        if fresh or self.state.mode != "OFFBOARD":
            self.lost["offboard"] = False if fresh else self.lost["offboard"]
            return
        action = OFFBOARD_LOSS_ACTIONS.get(self.p["COM_OBL_RC_ACT"], "hold")
        if action == "position":       # PX4's Position/Altitude/Stabilized: the sticks fly, if there are any
            action = "sticks" if self.manual_fresh(now) else "hold"
        self._once("offboard", "Offboard setpoints lost", action)

    def _datalink_loss(self, now):
        if self.gcs_last_wall is None or now - self.gcs_last_wall <= self.p["COM_DL_LOSS_T"]:
            self.lost["datalink"] = False
            return
        action = DATALINK_LOSS_ACTIONS.get(self.p["NAV_DLL_ACT"])
        if action:
            self._once("datalink", "GCS data link lost", action)

    def _manual_control_loss(self, now):
        """PX4's manual control loss, where a MANUAL_CONTROL stream (a joystick) flew a manual mode."""
        if self.manual_last_wall is None or self.manual_fresh(now):
            self.lost["rc"] = False
            return
        if self.state.mode not in MANUAL_MODES:
            return
        choice = self.p["NAV_RCL_ACT"]
        if choice == RCL_HOLD_NO_FAILSAFE:
            if not self.lost["rc"]:
                self.lost["rc"] = True
                self.events.statustext("Manual control lost: holding", 4)
                self._switch("AUTO.LOITER")
            return
        self._once("rc", "Manual control lost", RC_LOSS_ACTIONS.get(choice, "return"))

    def manual_fresh(self, now):
        return self.manual_last_wall is not None and now - self.manual_last_wall <= self.p["COM_RC_LOSS_T"]

    def _position_failsafe(self):
        """No position estimate (GPS lost) in a mode that needs one: a helicopter descends level where
        it is (PX4's Descend), a UGV stops; mode changes that need a position are refused meanwhile."""
        if self.est.position_ok:
            self.lost["position"] = False
            return
        if self.lost["position"] or self.state.mode == "MANUAL":
            return
        heli = self.nav.guide.can_fly
        if heli and self.nav.guide.landed:
            return
        self._once("position", "Position estimate lost (no GPS)", "land" if heli else "hold",
                   "descending" if heli else "stopping")

    def _battery_failsafe(self):
        """PX4's battery levels: low warns; critical and emergency take COM_LOW_BAT_ACT's action. The
        level only rises while armed (a sagging reading does not clear it), except on a recharge."""
        p, remaining = self.p, self.state.battery_remaining
        level = 3 if remaining < p["BAT_EMERGEN_THR"] else 2 if remaining < p["BAT_CRIT_THR"] else \
            1 if remaining < p["BAT_LOW_THR"] else 0
        if level == 0:
            self.battery_level = 0
        if level <= self.battery_level:
            return
        self.battery_level = level
        text = f"Battery {BATTERY_LEVELS[level]}: {remaining * 100:.0f}% remaining"
        if level == 1:
            self.events.statustext(text, 4)
            return
        action = BATTERY_ACTIONS.get(p["COM_LOW_BAT_ACT"], ("warn", "warn"))[level - 2]
        self._act("battery emergency" if level == 3 else "battery", text, action,
                  severity=0 if level == 3 else 2)

    def _geofence_failsafe(self):
        breach = self.geofence.check(self.clock.sim_s)
        if breach is None:
            self.lost["geofence"] = False
            return
        action = GEOFENCE_ACTIONS.get(self.p["GF_ACTION"])
        if action:
            self._once("geofence", f"Geofence breached: {breach}", action)

    def _failure_detector(self):
        """PX4's failure detector: roll or pitch beyond FD_FAIL_R / FD_FAIL_P for FD_FAIL_*_TTRI in flight
        is a critical failure, and the motors go off (flight termination)."""
        guide = self.nav.guide
        since = self.tilt_since
        if not guide.can_fly or guide.landed:
            since["roll"] = since["pitch"] = None
            return
        p, euler = self.p, self.est.euler
        roll_rad, pitch_rad = abs(euler[0]), abs(euler[1])
        if not p["FD_FAIL_R"] or roll_rad <= p["FD_FAIL_R"] * DEG:      # the hot path: within both limits
            since["roll"] = None
        else:
            self._tilted("roll", roll_rad, "FD_FAIL_R", "FD_FAIL_R_TTRI")
        if not p["FD_FAIL_P"] or pitch_rad <= p["FD_FAIL_P"] * DEG:
            since["pitch"] = None
        elif self.state.armed:
            self._tilted("pitch", pitch_rad, "FD_FAIL_P", "FD_FAIL_P_TTRI")

    def _tilted(self, axis, angle_rad, limit, trigger):
        now_s, since = self.clock.sim_s, self.tilt_since[axis]
        if since is None:
            self.tilt_since[axis] = now_s
        elif now_s - since >= self.p[trigger]:
            self._terminate(f"Critical failure detected: {axis} {math.degrees(angle_rad):.0f} deg beyond "
                            f"{limit} {self.p[limit]} deg for {self.p[trigger]:.2f} s: motors off")

    # --- failsafe actions -----------------------------------------------------------------------------
    def _once(self, cause, what, action, doing=None):
        """A failsafe's action, once per episode of its cause (self.lost[cause] until it clears)."""
        if self.lost[cause]:
            return
        self.lost[cause] = True
        doing = doing or ACTION_TEXT.get(action) or f"switching to {ACTION_MODES.get(action, 'POSCTL')}"
        self._act(cause, f"{what}: {doing}", action)

    def _act(self, cause, text, action, severity=2):
        """Report a failsafe and take its action, unless a failsafe as severe or more is in force (PX4
        keeps the most severe: a landing is not turned into a return). The vehicle state names the
        cause: HEARTBEAT system_status shows it (streams.py)."""
        s = self.state
        if action == "warn":
            self.events.statustext(text, 4 if severity == 2 else severity)
            return
        in_force = self.failsafe_severity if s.failsafe else -1
        self.events.statustext(text, severity)
        if SEVERITY[action] <= in_force:
            return
        if action == "terminate":
            self._terminate(None)
            return
        if action == "disarm":
            self.disarm(force=True)
            return
        self._switch(ACTION_MODES.get(action, "POSCTL"))
        s.failsafe, self.failsafe_severity = cause, SEVERITY[action]

    def _terminate(self, text):
        """Flight termination, as far as a simulator goes: the motors off (disarmed), latched until the
        autopilot restarts (PX4's); reported as PX4 does, in MANUAL with MAV_STATE_FLIGHT_TERMINATION."""
        if text:
            self.events.statustext(text, 0)
        self._switch("MANUAL")
        self.state.failsafe, self.failsafe_severity = "terminated", SEVERITY["terminate"]
        self.disarm(force=True)

    def _switch(self, mode):
        if mode not in self.allowed_modes:
            mode = "AUTO.LOITER"
        old = self.state.mode
        if old != mode:
            self.state.mode = mode
            self.nav.mode_changed(old, mode)
            self.events.mode_changed()

    def battery_fault_remaining(self):
        """What an injected wrong battery monitor reads: just below the threshold SYS_FAIL_BAT_LVL picks
        (PX4's failure injection), or a fixed 12% (this simulator's, level 0)."""
        level = self.p["SYS_FAIL_BAT_LVL"]
        if not level:
            return BATTERY_FAULT_REMAINING
        threshold = self.p[("BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR")[level - 1]]
        return max(threshold - 0.01, 0.0)
