"""Commander: arming with pre-arm checks, mode changes with their preconditions, home, failsafes.

Each refusal returns a reason, which the caller sends as a STATUSTEXT next to the DENIED ack.
"""
import math

from pymavlink.dialects.v20 import common as mavlink

from . import modes
from .state import Home

FORCE_ARM_MAGIC = (21196, 2989)   # MAVSDK's and QGC's force values
OFFBOARD_ENTRY_MAX_AGE_S = 0.5    # a setpoint must be this fresh to enter OFFBOARD (wall clock)
HOME_ALT_MIN_M, HOME_ALT_MAX_M = -1000.0, 10000.0     # a home outside: a typo or an attack, refused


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
        self.battery_warned = None

    # --- checks ---------------------------------------------------------------------------------
    def prearm_failure(self):
        """Why the vehicle cannot arm right now, or None."""
        s, e = self.state, self.est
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
        return None

    # --- arming ---------------------------------------------------------------------------------
    def arm(self, force=False):
        if self.state.armed:
            return None
        reason = None if force else self.prearm_failure()
        if reason:
            return f"Arming denied: {reason}"
        self.state.armed = True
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
        if self.state.failsafe == "position":
            self.state.failsafe = None            # disarmed on the ground: the next flight starts clean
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
        self.state.failsafe = None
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

    # --- failsafes (checked every step) -------------------------------------------------------
    def check_failsafes(self):
        s = self.state
        if not s.armed:
            return
        now = self.clock.wall()
        if s.mode == "OFFBOARD" and now - self.offboard_last_wall > self.p["COM_OF_LOSS_T"]:
            action = {1: "AUTO.RTL", 2: "AUTO.LAND"}.get(self.p["COM_OBL_RC_ACT"], "AUTO.LOITER")
            self._failsafe(f"Offboard setpoints lost: switching to {action}", action)
        if self.gcs_last_wall is not None and self.p["NAV_DLL_ACT"] and \
                now - self.gcs_last_wall > self.p["COM_DL_LOSS_T"] and s.failsafe != "datalink":
            action = {1: "AUTO.LOITER", 2: "AUTO.RTL", 3: "AUTO.LAND"}[self.p["NAV_DLL_ACT"]]
            self._failsafe(f"GCS data link lost: switching to {action}", action)
            s.failsafe = "datalink"
        self._position_failsafe()
        level = "critical" if s.battery_remaining < self.p["BAT_CRIT_THR"] else \
            "low" if s.battery_remaining < self.p["BAT_LOW_THR"] else None
        if level and level != self.battery_warned:
            self.battery_warned = level
            if level == "critical" and s.mode not in ("AUTO.RTL", "AUTO.LAND"):
                self._failsafe("Battery critical: returning to launch", "AUTO.RTL")
            else:
                self.events.statustext(f"Battery {level}: {s.battery_remaining * 100:.0f}% remaining", 4)

    def _position_failsafe(self):
        """No position estimate (GPS lost) in a mode that needs one: a helicopter descends level where
        it is (PX4's Descend), a UGV stops; mode changes that need a position are refused meanwhile."""
        s = self.state
        if s.failsafe == "position" or self.est.position_ok or s.mode == "MANUAL":
            return
        heli = self.nav.guide.can_fly
        if heli and self.nav.guide.landed:
            return
        self._failsafe("Position estimate lost (no GPS): " + ("descending" if heli else "stopping"),
                       "AUTO.LAND" if heli else "AUTO.LOITER")
        s.failsafe = "position"

    def _failsafe(self, text, mode):
        self.events.statustext(text, 2)
        if mode not in self.allowed_modes:
            mode = "AUTO.LOITER"
        old = self.state.mode
        if old != mode:
            self.state.mode = mode
            self.nav.mode_changed(old, mode)
            self.events.mode_changed()
