"""Navigator: turns the active mode and the stored mission into a Setpoint for the controllers, and
reports mission progress (current item, items reached, mission_state, landed state).

What a vehicle does for each action (drive to a point, hold, take off, land, orbit, follow) is its
guidance's business (rover/guidance.py, heli/guidance.py); this module decides which action, when.
Everything runs on simulated time, so a mission flown in lockstep is deterministic.
"""
import math

from pymavlink.dialects.v20 import common as mavlink

from .setpoint import Setpoint

C = mavlink
NAV_COMMANDS_ROVER = {C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_UNLIM, C.MAV_CMD_NAV_LOITER_TIME,
                      C.MAV_CMD_NAV_RETURN_TO_LAUNCH, C.MAV_CMD_NAV_DELAY}
NAV_COMMANDS_HELI = NAV_COMMANDS_ROVER | {C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_LOITER_TURNS}
DO_COMMANDS = {C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_CMD_DO_SET_HOME, C.MAV_CMD_DO_JUMP,
               C.MAV_CMD_DO_SET_ROI_LOCATION, C.MAV_CMD_DO_SET_ROI_NONE, C.MAV_CMD_DO_SET_ROI,
               C.MAV_CMD_DO_MOUNT_CONTROL, C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
               C.MAV_CMD_IMAGE_START_CAPTURE, C.MAV_CMD_IMAGE_STOP_CAPTURE, C.MAV_CMD_VIDEO_START_CAPTURE,
               C.MAV_CMD_VIDEO_STOP_CAPTURE, C.MAV_CMD_SET_CAMERA_MODE, C.MAV_CMD_DO_SET_CAM_TRIGG_DIST}
POSITION_ITEMS = (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LOITER_UNLIM,
                  C.MAV_CMD_NAV_LOITER_TURNS, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_TAKEOFF)
FOLLOW_TARGET_TIMEOUT_S = 2.5     # wall clock: the target's sender runs on it
FOLLOW_FLOOR_M = 2.0              # follow-me never brings a helicopter lower than this above home
LANDING_TARGET_TIMEOUT_S = 1.0    # wall clock
ORBIT_HEIGHT_TOL_M = 0.5          # DO_ORBIT's altitude: reached within this before the circle begins
ORBIT_FOREVER_TURNS = 1000.0      # an orbit lasts until the mode changes

NO_MISSION, NOT_STARTED, ACTIVE, PAUSED, COMPLETE = (C.MISSION_STATE_NO_MISSION, C.MISSION_STATE_NOT_STARTED,
                                                     C.MISSION_STATE_ACTIVE, C.MISSION_STATE_PAUSED,
                                                     C.MISSION_STATE_COMPLETE)


class Navigator:
    def __init__(self, state, estimator, params, missions, clock, events, guidance):
        self.state = state
        self.est = estimator
        self.p = params.values      # the live dict: plain lookups on the hot path
        self.missions = missions
        self.clock = clock
        self.events = events        # .item_reached, .current_changed, .statustext, .set_home, .request_disarm
        self.guide = guidance
        self.current_seq = 0
        self.mission_state = NO_MISSION
        self.cruise_speed = None    # from DO_CHANGE_SPEED / DO_REPOSITION, cleared with a new mission
        self.hold_target = None     # NED point of the hold (AUTO.LOITER) mode
        self.hold_yaw = None
        self.orbit = None           # (centre, radius, speed, altitude down) in POSCTL.ORBIT (DO_ORBIT)
        self.roi = None             # NED point to face (DO_SET_ROI_LOCATION)
        self.item_started_s = None  # time the current item's position was reached
        self.leg_origin = None
        self.jump_counts = {}
        self.phase = None           # per-mode sub-state: "climb", "transit", "descend", "landed", ...
        self.takeoff_down = None    # AUTO.TAKEOFF target (NED down)
        self.rtl_down = None        # cruise altitude of a helicopter's return (NED down)
        self.land_over = None       # the point above a NAV_LAND item's landing spot
        self._leg_key, self._leg = None, None
        self.landed_since_s = None
        self.follow_target = None   # (ned, vel_ned, wall_time)
        self.landing_target = None  # (ned, wall_time) from LANDING_TARGET
        self.offboard = None        # offboard.Offboard: the last accepted offboard setpoint
        self.climb_down = None      # hold: finish this climb (NED down) first (a goto during a takeoff)
        self._takeoff_left = None   # the takeoff a switch to hold interrupted (its NED down)
        self.manual = (0.0, 0.0)
        self.setpoint = Setpoint()
        self._ned_frame, self._ned_cache = None, {}      # mission coordinates already converted
        self._item_ned_cache = {}                        # id(item) -> (item, frame, home, can_fly, NED)
        self._mode_steps = {"AUTO.MISSION": self._mission_step, "AUTO.LOITER": self._hold_step,
                            "AUTO.RTL": self._rtl_step, "AUTO.TAKEOFF": self._takeoff_step,
                            "AUTO.LAND": self._land_step, "AUTO.PRECLAND": self._precland_step,
                            "AUTO.FOLLOW_TARGET": self._follow_step, "OFFBOARD": self._offboard_step,
                            "POSCTL.ORBIT": self._orbit_step}

    # --- mission bookkeeping ---------------------------------------------------------------------
    def mission_changed(self):
        items = self.missions.mission
        self.current_seq = 0
        self.cruise_speed = None
        self.jump_counts = {}
        self.item_started_s = None
        self.leg_origin = None
        self.phase = None
        self.mission_state = NOT_STARTED if items else NO_MISSION
        if self.state.mode == "AUTO.MISSION" and self.state.armed and items:
            self.mission_state = ACTIVE
        self.events.current_changed()

    def set_current(self, seq) -> bool:
        if not 0 <= seq < len(self.missions.mission):
            return False
        self.current_seq = seq
        self.item_started_s = None
        self.leg_origin = None
        self.phase = None
        if self.mission_state == COMPLETE:
            self.mission_state = ACTIVE if self.state.mode == "AUTO.MISSION" else PAUSED
        self.events.current_changed()
        return True

    def mode_changed(self, old, new):
        if old == "AUTO.MISSION" and new != "AUTO.MISSION" and self.mission_state == ACTIVE:
            self.mission_state = PAUSED
        self.phase = None
        self.orbit = None
        # A switch to hold during a takeoff (MAVSDK's goto_location() sends HOLD, then DO_REPOSITION):
        # a reposition in that hold first finishes the climb, as PX4 does (reposition()).
        self._takeoff_left = self.takeoff_down if old == "AUTO.TAKEOFF" and self.guide.can_fly else None
        self.climb_down = None
        self.takeoff_down = None
        if new == "AUTO.MISSION":
            self._resume_mission()
        if new == "AUTO.LOITER":
            self.hold_target = tuple(self.est.pos)
            self.hold_yaw = self.est.euler[2]
        if new in ("AUTO.RTL", "AUTO.LAND", "AUTO.PRECLAND"):
            self.leg_origin = tuple(self.est.pos)
        self.events.current_changed()

    def _resume_mission(self):
        if not self.missions.mission:
            return
        if self.mission_state == COMPLETE:
            self.current_seq = 0
            self.jump_counts = {}
        self.leg_origin = tuple(self.est.pos)
        self.item_started_s = None
        self.mission_state = ACTIVE if self.state.armed else NOT_STARTED

    def armed_changed(self, armed):
        self.landed_since_s = None
        if armed and self.state.mode == "AUTO.MISSION" and self.missions.mission:
            self._resume_mission()
            self.events.current_changed()
        if not armed and self.mission_state == ACTIVE:
            self.mission_state = PAUSED
            self.events.current_changed()

    def mode_reselected(self, mode):
        """The mode asked for is the one flying: nothing changes (a new DO_ORBIT sets its own circle)."""

    def reposition(self, ned, yaw_rad=None):
        """DO_REPOSITION in hold: fly to ned. A helicopter still taking off (spooling up on the ground
        or climbing) when it came first climbs to its takeoff altitude, then flies there (PX4)."""
        self.hold_target = tuple(ned)
        self.orbit = None
        self.leg_origin = tuple(self.est.pos)
        if yaw_rad is not None and math.isfinite(yaw_rad):
            self.hold_yaw = yaw_rad
        if self._takeoff_left is not None and self.state.armed:
            self.climb_down, self._takeoff_left = self._takeoff_left, None

    def braking_point(self):
        """Where the vehicle comes to rest from its ground speed at the planned deceleration: PX4's
        pause holds there, rather than turning back to where the pause was asked."""
        vn, ve = self.est.vel[0], self.est.vel[1]
        north, east, down = self.est.pos
        speed = math.hypot(vn, ve)
        if speed < 0.05:
            return (north, east, down)
        decel = self.p["MPC_ACC_HOR"] if self.guide.can_fly else self.p["RO_DECEL_LIM"]
        ahead = speed / (2.0 * decel)           # the braking distance over the speed
        return (north + vn * ahead, east + ve * ahead, down)

    def start_orbit(self, centre, radius, speed, down):
        """The circle of POSCTL.ORBIT: it climbs or descends to `down` first, where it is."""
        self.orbit = (tuple(centre), radius, speed, down)
        self.phase = "orbit-height" if abs(self.est.pos[2] - down) > ORBIT_HEIGHT_TOL_M else None
        self.hold_target = (self.est.pos[0], self.est.pos[1], down)

    # --- per-step ---------------------------------------------------------------------------------
    def update(self) -> Setpoint:
        s = self.state
        g = self.guide
        if not s.armed:
            self.setpoint = g.idle()
            self._landed_state(None)
            return self.setpoint
        if s.failsafe == "position":
            step = self._position_lost_step
        else:
            g.level_descent(False)
            step = self._mode_steps.get(s.mode)
        self.setpoint = step() if step else g.manual(self.manual, s.mode)
        self._landed_state(self.setpoint)
        self._auto_disarm()
        return self.setpoint

    def _landed_state(self, sp):
        if not self.guide.can_fly:
            # PX4's RoverLandDetector: landed while disarmed, and where Return mode has brought it home
            # (unless RTL_LAND_DELAY is -1); armed anywhere else it is "in air" (MAVSDK's in_air).
            home = self.phase == "home" and self.state.mode == "AUTO.RTL" and self.p["RTL_LAND_DELAY"] >= 0
            self.state.landed_state = C.MAV_LANDED_STATE_ON_GROUND if sp is None or home \
                else C.MAV_LANDED_STATE_IN_AIR
            return
        if self.guide.landed:
            state = C.MAV_LANDED_STATE_TAKEOFF if sp is not None and sp.kind == "trajectory" \
                else C.MAV_LANDED_STATE_ON_GROUND
        elif sp is not None and sp.kind == "land":
            state = C.MAV_LANDED_STATE_LANDING
        else:
            state = C.MAV_LANDED_STATE_IN_AIR
        self.state.landed_state = state

    def _auto_disarm(self):
        """A vehicle that has landed in an automatic mode disarms after COM_DISARM_LAND seconds: a helicopter
        on the ground, a UGV that Return mode brought home (PX4's commander on its land detector)."""
        if not self.guide.can_fly:
            if self.state.landed_state != C.MAV_LANDED_STATE_ON_GROUND:
                self.landed_since_s = None
                return
        elif self.setpoint.kind != "ground":
            self.landed_since_s = None
            return
        elif self.phase != "landed":
            return
        if self.landed_since_s is None:
            self.landed_since_s = self.clock.sim_s
        elif self.clock.sim_s - self.landed_since_s >= self.p["COM_DISARM_LAND"] > 0:
            self.landed_since_s = None
            self.events.request_disarm("landed")

    def _speed(self):
        return self.cruise_speed or self.p["MPC_XY_CRUISE"]

    def _dist(self, ned):
        return math.hypot(ned[0] - self.est.pos[0], ned[1] - self.est.pos[1])

    def _face(self, point):
        if point is None or self._dist(point) < 1.0:
            return None
        return math.atan2(point[1] - self.est.pos[1], point[0] - self.est.pos[0])

    # --- modes ------------------------------------------------------------------------------------
    def _hold_step(self):
        if self.climb_down is not None:
            sp, done = self.guide.takeoff(self.climb_down)
            if not done:
                return sp
            self.climb_down = None
            self.events.statustext("Takeoff complete: flying to the reposition target", 6)
        return self.guide.hold(self.hold_target, self.hold_yaw)

    def _orbit_step(self):
        if self.orbit is None or not self.guide.can_fly or self.guide.landed:
            return self.guide.hold(self.hold_target, self.hold_yaw)
        centre, radius, speed, down = self.orbit
        if self.phase == "orbit-height":
            sp = self.guide.goto(self.hold_target, None, self.p["MPC_Z_VEL_MAX_UP"])
            if self.guide.arrived(self.hold_target, ORBIT_HEIGHT_TOL_M, True):
                self.phase = None
            return sp
        sp, _ = self.guide.orbit(centre, radius, speed, ORBIT_FOREVER_TURNS)
        return sp

    def _takeoff_step(self):
        if self.takeoff_down is None:
            self.takeoff_down = self.est.pos[2] - self.p["MIS_TAKEOFF_ALT"]
        sp, done = self.guide.takeoff(self.takeoff_down)
        if done:
            self.events.statustext("Takeoff complete: holding", 6)
            self.takeoff_down = None
            self.events.switch_mode("AUTO.LOITER")
        return sp

    def _position_lost_step(self):
        """Without a position: a helicopter lands level where it is, a UGV stops (commander.py)."""
        if not self.guide.can_fly:
            return self.guide.hold(None, None)
        self.guide.level_descent(True)
        return self._land_step()

    def _land_step(self):
        sp, landed = self.guide.land(None)
        if landed and self.phase != "landed":
            self.phase = "landed"
            self.events.statustext("Landed", 6)
        return sp

    def _precland_step(self):
        """Land on the LANDING_TARGET while it is fresh; a plain landing when it is lost.

        The target's velocity is feed-forward: the target's own FOLLOW_TARGET stream when there is
        one (a UGV knows its velocity better than a camera does), else the camera fixes' trend.
        Descent is gated: while the pad is further off than PLD_HACC_RAD (plus 10 % of the height),
        the helicopter tracks it at constant height instead of descending beside it.
        """
        lt = self.landing_target
        fresh = lt is not None and self.clock.sim_s - lt[1] < LANDING_TARGET_TIMEOUT_S
        if not fresh:
            sp, landed = self.guide.land(None)
        else:
            vel = lt[2]
            ft = self.follow_target
            if ft is not None and self.clock.wall() - ft[2] < 1.0:
                vel = ft[1]
            height = lt[0][2] - self.est.pos[2]
            error = math.hypot(lt[0][0] - self.est.pos[0], lt[0][1] - self.est.pos[1])
            if error > self.p.get("PLD_HACC_RAD", 0.3) + 0.1 * height and height > 0.5:
                sp = self.guide.track_point((lt[0][0], lt[0][1], self.est.pos[2]), (vel[0], vel[1], 0.0))
                self.guide.key = "land"          # still landing: the touchdown logic stays armed
                return sp
            sp, landed = self.guide.land(lt[0], vel)
        if landed and self.phase != "landed":
            self.phase = "landed"
            self.events.statustext("Landed on target" if fresh else "Landed (no target)", 6)
        return sp

    def _rtl_step(self):
        home = self.state.home
        if home is None:
            return self.guide.hold(None, None)
        if not self.guide.can_fly:
            if self.phase is None and self._dist(home.ned) < self.p["NAV_ACC_RAD"] and self.guide.ground_speed() < 0.1:
                self.phase = "home"
                self.events.statustext("RTL: home reached", 6)
            return self.guide.goto(home.ned, self.leg_origin, self._speed(), stop=True)
        return self._heli_return(home.ned)

    def _heli_return(self, home_ned):
        """Climb to RTL_RETURN_ALT (if lower), fly home at that altitude, land."""
        if self.guide.landed and self.phase in (None, "landed"):
            self.phase = "landed" if self.phase else None
            return self.guide.ground()
        cruise_down = min(self.est.pos[2], home_ned[2] - self.p["RTL_RETURN_ALT"])
        if self.phase is None:
            self.phase = "climb"
        if self.phase == "climb":
            top = (self.est.pos[0], self.est.pos[1], cruise_down) if self.leg_origin is None else \
                (self.leg_origin[0], self.leg_origin[1], cruise_down)
            sp = self.guide.goto(top, None, self.p["MPC_Z_VEL_MAX_UP"])
            if self.guide.arrived(top, 1.0, True):
                self.phase, self.rtl_down = "transit", top[2]
            return sp
        if self.phase == "transit":
            over_home = (home_ned[0], home_ned[1], self.rtl_down)
            sp = self.guide.goto(over_home, None, self._speed(), yaw=self._face(over_home))
            if self.guide.arrived(over_home, self.p["NAV_ACC_RAD"], True):
                self.phase = "descend"
                self.events.statustext("RTL: over home, landing", 6)
            return sp
        sp, landed = self.guide.land((home_ned[0], home_ned[1], home_ned[2]))
        if landed:
            self.phase = "landed"
            self.events.statustext("RTL: landed", 6)
        return sp

    def _follow_step(self):
        ft = self.follow_target
        if ft is None or self.clock.wall() - ft[2] > FOLLOW_TARGET_TIMEOUT_S:
            return self.guide.hold(None, None)
        if self.guide.can_fly and self.guide.landed:
            sp, _ = self.guide.takeoff(self.est.pos[2] - self.p["MIS_TAKEOFF_ALT"])
            return sp
        target = ft[0]
        if self.guide.can_fly:
            target = (target[0], target[1], self._follow_reference_down(target[2]))
        return self.guide.follow(target, ft[1])

    def _follow_reference_down(self, target_down):
        """What follow-me flies FLW_TGT_HT above: home's altitude (FLW_TGT_ALT_M 0, PX4's default; 1,
        terrain, the same, having no terrain data) or the target's (2) - but never so low that the
        helicopter would be under FOLLOW_FLOOR_M above home, whatever altitude the target reports."""
        home = self.state.home
        if home is None:
            return target_down
        reference = target_down if self.p["FLW_TGT_ALT_M"] == 2 else home.ned[2]
        return min(reference, home.ned[2] + self.p["FLW_TGT_HT"] - FOLLOW_FLOOR_M)

    def _offboard_step(self):
        o = self.offboard
        if o is None:
            return self.guide.hold(None, None)
        if not self.guide.can_fly:
            if o.kind == "position":
                return self.guide.goto(o.position, None, self.p["MPC_XY_CRUISE"], stop=True, yaw=o.yaw)
            if o.kind == "velocity":
                return self.guide.velocity(o.velocity, o.yaw)
            return self.guide.hold(None, None)
        if o.kind == "attitude":
            return self.guide.attitude(o.attitude, o.body_rates, o.thrust)
        if o.kind == "position":
            return self.guide.track_point(o.position, o.velocity, o.yaw, o.yaw_rate)
        return self.guide.velocity(o.velocity, o.yaw, o.yaw_rate)

    # --- mission execution -----------------------------------------------------------------------
    def _mission_step(self) -> Setpoint:
        items = self.missions.mission
        if self.mission_state != ACTIVE or not items:
            return self.guide.hold(None, None)
        for _ in range(len(items) + 1):          # run DO items instantly, then the next NAV item
            if self.current_seq >= len(items):
                return self._finish()
            item = items[self.current_seq]
            if item.command in DO_COMMANDS:
                self._do_item(item)
                continue
            return self._nav_item(item)
        return self._finish()

    def _advance(self, reached_seq, notify=True):
        if notify:
            self.events.item_reached(reached_seq)
        self.item_started_s = None
        self.phase = None
        if reached_seq + 1 >= len(self.missions.mission):
            self._finish()           # stays on the last item: MISSION_CURRENT never points past the end
            return
        self.current_seq = reached_seq + 1
        self.events.current_changed()

    def _finish(self):
        if self.mission_state != COMPLETE:
            self.mission_state = COMPLETE
            self.current_seq = max(len(self.missions.mission) - 1, 0)
            self.events.statustext("Mission finished", 6)
            self.events.current_changed()
            self.hold_target = tuple(self.est.pos)
            if self.guide.landed:
                self.phase = "landed"     # a mission that ended with a landing: disarm soon
        return self.guide.hold(self.hold_target, None)

    def _do_item(self, item):
        seq = item.seq
        if item.command == C.MAV_CMD_DO_CHANGE_SPEED:
            if item.param2 > 0:
                self.cruise_speed = item.param2
        elif item.command == C.MAV_CMD_DO_SET_HOME:
            self.events.set_home(None if item.param1 >= 0.5 else item)
        elif item.command == C.MAV_CMD_DO_SET_ROI_LOCATION:
            self.roi = self._item_ned(item)
        elif item.command == C.MAV_CMD_DO_SET_ROI_NONE:
            self.roi = None
        elif item.command == C.MAV_CMD_DO_JUMP:
            target, repeats = int(item.param1), int(item.param2)
            done = self.jump_counts.get(seq, 0)
            if 0 <= target < len(self.missions.mission) and (repeats < 0 or done < repeats):
                self.jump_counts[seq] = done + 1
                self.current_seq = target
                self.leg_origin = tuple(self.est.pos)
                self.events.current_changed()
                return
        self._advance(seq, notify=False)

    def _to_ned(self, lat_deg, lon_deg, alt_m):
        """frame.to_ned, remembered: the guidance asks for the same mission points at 100 Hz."""
        frame = self.est.frame
        if frame is not self._ned_frame:
            self._ned_frame, self._ned_cache = frame, {}
        key = (lat_deg, lon_deg, alt_m)
        ned = self._ned_cache.get(key)
        if ned is None:
            if len(self._ned_cache) > 512:
                self._ned_cache.clear()
            ned = self._ned_cache[key] = frame.to_ned(lat_deg, lon_deg, alt_m)
        return ned

    def _item_ned(self, item):
        """NED of a mission item; "here" for 0/0 coordinates; altitude relative to home if framed so."""
        frame = self.est.frame
        if not item.is_global or frame is None:
            return tuple(self.est.pos)
        if item.x == 0 and item.y == 0:
            return self._item_ned_at(item, frame)
        home, can_fly = self.state.home, self.guide.can_fly
        cached = self._item_ned_cache.get(id(item))        # asked every step for the item being flown
        if cached is not None and cached[0] is item and cached[1] is frame and cached[2] is home \
                and cached[3] == can_fly:
            return cached[4]
        if len(self._item_ned_cache) > 16:
            self._item_ned_cache.clear()
        ned = self._item_ned_at(item, frame)
        self._item_ned_cache[id(item)] = (item, frame, home, can_fly, ned)
        return ned

    def _item_ned_at(self, item, frame):
        home = self.state.home
        here = tuple(self.est.pos)
        if not self.guide.can_fly:
            alt_down = 0.0
        elif item.relative_alt and home:
            alt_down = home.ned[2] - item.z
        else:
            alt_down = self._to_ned(frame.origin[0], frame.origin[1], item.z)[2]
        if item.x == 0 and item.y == 0:
            return (here[0], here[1], alt_down if self.guide.can_fly else 0.0)
        ned = self._to_ned(item.lat_deg, item.lon_deg, frame.origin[2])
        return (ned[0], ned[1], alt_down)

    def _is_home_line(self, item):
        """A `wp load` file's line 0: a NAV_WAYPOINT at the home position (QGC WPL / ArduPilot
        convention). With MIS_WPL_HOME it is taken as home, not flown (a helicopter would otherwise
        descend to the ground to reach it)."""
        home = self.state.home
        if item.seq != 0 or item.command != C.MAV_CMD_NAV_WAYPOINT or not item.is_global or home is None \
                or not self.p.get("MIS_WPL_HOME", 0) or self.est.frame is None:
            return False
        ned = self._to_ned(item.lat_deg, item.lon_deg, home.alt_m)
        alt_ok = item.relative_alt and abs(item.z) < 1.0 or not item.relative_alt and abs(item.z - home.alt_m) < 2.0
        return math.hypot(ned[0] - home.ned[0], ned[1] - home.ned[1]) < 2.0 and alt_ok

    def _nav_item(self, item):
        now = self.clock.sim_s
        seq = item.seq
        cmd = item.command
        if self._is_home_line(item):
            self._advance(seq, notify=False)
            return self.guide.hold(None, None)
        if cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._mission_rtl(seq)
        if cmd == C.MAV_CMD_NAV_DELAY:
            if self.item_started_s is None:
                self.item_started_s = now
            if now - self.item_started_s >= max(item.param1, 0.0):
                self._advance(seq)
            return self.guide.hold(None, None)       # wait where it stands
        if self.guide.can_fly:
            return self._heli_item(item, self._item_ned(item))
        if self.leg_origin is None:
            self.leg_origin = tuple(self.est.pos)
        target, stop, next_ned, radius, hold_s = self._ground_leg(item)
        if self.item_started_s is None:
            if not self.guide.arrived(target, radius, stop):
                return self.guide.goto(target, self.leg_origin, self._speed(), stop, next_ned)
            self.item_started_s = now
        if cmd == C.MAV_CMD_NAV_LOITER_UNLIM:
            return self.guide.hold(target, None)
        if now - self.item_started_s >= hold_s:
            self.leg_origin = target
            self.hold_target = target
            self._advance(seq)
            if stop:
                return self.guide.hold(None, None)
            return self._mission_step()
        return self.guide.hold(None, None)

    def _mission_rtl(self, seq):
        """A NAV_RETURN_TO_LAUNCH item hands over to Return mode, as PX4 does: the mission moves past it (is
        finished if it was the last) with no MISSION_ITEM_REACHED, which PX4 does not send for it (MAVSDK's
        is_mission_finished counts on that), and the vehicle reports AUTO.RTL while it returns."""
        self._advance(seq, notify=False)
        if self.state.home is not None:
            self.events.switch_mode("AUTO.RTL")
        return self.guide.hold(None, None)

    def _heli_item(self, item, target):
        """One helicopter mission item: take off first if on the ground, then fly it."""
        cmd, seq, now = item.command, item.seq, self.clock.sim_s
        if cmd == C.MAV_CMD_NAV_TAKEOFF or (self.guide.landed and cmd != C.MAV_CMD_NAV_LAND
                                             and self.phase != "landed"):
            home_down = self.state.home.ned[2] if self.state.home else 0.0
            down = min(target[2], home_down - self.p["MIS_TAKEOFF_ALT"])
            sp, done = self.guide.takeoff(down)
            if done and cmd == C.MAV_CMD_NAV_TAKEOFF:
                self._advance(seq)
            return sp
        if cmd == C.MAV_CMD_NAV_LAND:
            if self.phase is None:
                self.phase, self.land_over = "approach", (target[0], target[1], self.est.pos[2])
            if self.phase == "approach":
                # Fly over the landing point at the height the item started at (fixed once: a target
                # that moved with the helicopter's own altitude would restart the leg every step).
                over = self.land_over
                sp = self.guide.goto(over, None, self._speed(), yaw=self._face(over))
                if self.guide.arrived(over, self.p["NAV_ACC_RAD"], True):
                    self.phase = "descend"
                return sp
            sp, landed = self.guide.land((target[0], target[1], 0.0))
            if landed:
                self.phase = "landed"
                self._advance(seq)
                self.phase = "landed"
            return sp
        if cmd == C.MAV_CMD_NAV_LOITER_TURNS:
            if self.phase is None:
                self.phase = "orbit"
            radius = abs(item.param3) if item.param3 else 10.0
            speed = self._speed() if item.param3 >= 0 else -self._speed()
            sp, done = self.guide.orbit((target[0], target[1]), radius, speed, max(item.param1, 0.0),
                                        down_end=target[2])
            if done:
                self._advance(seq)
            return sp
        yaw = self._face(self.roi) if self.roi is not None else self._face(target)
        if self.item_started_s is None:
            sp = self.guide.goto(target, None, self._speed(), yaw=yaw)
            radius = item.param2 if (cmd == C.MAV_CMD_NAV_WAYPOINT and item.param2 > 0) else self.p["NAV_ACC_RAD"]
            if not self.guide.arrived(target, radius, True):
                return sp
            self.item_started_s = now
        hold_s = item.param1 if cmd in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME) else 0.0
        if cmd == C.MAV_CMD_NAV_LOITER_UNLIM or now - self.item_started_s < hold_s:
            return self.guide.hold(target, self._face(self.roi) if self.roi is not None else None)
        self.hold_target = target
        self._advance(seq)
        return self.guide.hold(target, None)

    def _ground_leg(self, item):
        """(target, stop there?, next waypoint, acceptance radius, hold time) of a ground vehicle's
        item, worked out once per item (the control loop asks every cycle)."""
        key = (item.seq, id(self.missions.mission), self.state.home and self.state.home.ned)
        if self._leg_key != key:
            cmd, seq = item.command, item.seq
            hold_s = item.param1 if cmd in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME) else 0.0
            is_last_nav = not any(it.command not in DO_COMMANDS for it in self.missions.mission[seq + 1:])
            stop = hold_s > 0 or cmd in (C.MAV_CMD_NAV_LOITER_UNLIM, C.MAV_CMD_NAV_LOITER_TIME) or is_last_nav
            radius = item.param2 if (cmd == C.MAV_CMD_NAV_WAYPOINT and item.param2 > 0) else self.p["NAV_ACC_RAD"]
            self._leg = (self._item_ned(item), stop, None if stop else self._next_nav_ned(seq), radius, hold_s)
            self._leg_key = key
        return self._leg

    def _next_nav_ned(self, seq):
        for item in self.missions.mission[seq + 1:]:
            if item.command in DO_COMMANDS:
                continue
            if item.command in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LOITER_UNLIM):
                return self._item_ned(item)
            return None
        return None
