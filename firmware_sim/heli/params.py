"""The single-rotor helicopter's parameter table.

PX4 multicopter names (MC_*, MPC_*) for the rate, attitude, position and altitude loops, ArduPilot
names (ATC_*) for its attitude input shaping and hover roll trim, and ArduPilot-TradHeli-style H_*
names for what only a helicopter has (collective, rotor run-up, tail feed-forward, land detector).
Units are SI except where PX4/ArduPilot users expect degrees; the doc string says which.
Defaults are the values tuned on the X-Cell 60 plant (bridge/plants/heli.py) with the default
sensor noise; the derivation of the feed-forward values is in the comments.
"""
from ..params import COMMON_PARAMS, fparam, iparam

HELI_PARAMS = list(COMMON_PARAMS) + [
    # --- body-rate loop (400 Hz): PID on the gyro, output = cyclic / pedal in [-1, 1] -----------------
    # Quasi-steady flapping gives p = (A_lat * cyclic range / tau_flap) * u = 5.9 rad/s per unit of
    # cyclic, so FF ~ 1/5.9 = 0.17: the loop is feed-forward dominant.  P and D stay small: the
    # servo lag (38 rad/s, zeta 0.5) plus 20 ms delay leave no phase to damp the 20 rad/s
    # flap-body mode with feedback (D > 0.005 rings it, P > 0.03 lowers its damping).
    fparam("MC_ROLLRATE_P", 0.02, 0, 1, "roll-rate P [cyclic per rad/s]"),
    fparam("MC_ROLLRATE_I", 0.6, 0, 5, "roll-rate I [cyclic per rad]"),
    fparam("MC_ROLLRATE_D", 0.004, 0, 0.1, "roll-rate D on the measured rate [cyclic s per rad/s]"),
    fparam("MC_ROLLRATE_FF", 0.135, 0, 1, "roll-rate feed-forward [cyclic per rad/s]"),
    fparam("MC_RR_INT_LIM", 0.3, 0, 1, "roll-rate integrator limit [cyclic]"),
    fparam("MC_PITCHRATE_P", 0.03, 0, 1, "pitch-rate P [cyclic per rad/s]"),
    fparam("MC_PITCHRATE_I", 0.3, 0, 5, "pitch-rate I [cyclic per rad]"),
    fparam("MC_PITCHRATE_D", 0.004, 0, 0.1, "pitch-rate D on the measured rate [cyclic s per rad/s]"),
    fparam("MC_PITCHRATE_FF", 0.15, 0, 1, "pitch-rate feed-forward [cyclic per rad/s]"),
    fparam("MC_PR_INT_LIM", 0.3, 0, 1, "pitch-rate integrator limit [cyclic]"),
    fparam("MC_YAWRATE_P", 0.25, 0, 2, "yaw-rate P [pedal per rad/s]"),
    fparam("MC_YAWRATE_I", 0.3, 0, 5, "yaw-rate I [pedal per rad]"),
    fparam("MC_YAWRATE_D", 0.0, 0, 0.1, "yaw-rate D on the measured rate [pedal s per rad/s]"),
    fparam("MC_YAWRATE_FF", 0.05, 0, 1, "yaw-rate feed-forward [pedal per rad/s]"),
    fparam("MC_YR_INT_LIM", 0.3, 0, 1, "yaw-rate integrator limit [pedal]"),
    fparam("H_RAT_REF_HZ", 5.0, 0.5, 50, "natural frequency of the body-rate reference model [Hz]"),
    # The feed-forward of a rate step inverts the flap-body modes (reference 5.8: roll 20 rad/s
    # zeta 0.25, pitch 14.6 rad/s zeta 0.34) and the tail's first-order yaw response; the damping
    # ratios used (0.6) are higher than the plant's, tuned to absorb the servo lag.
    fparam("H_RLL_FB_HZ", 3.2, 0.5, 20, "roll flap-body mode frequency for the feed-forward [Hz]"),
    fparam("H_RLL_FB_ZETA", 0.6, 0, 2, "roll flap-body mode damping ratio for the feed-forward"),
    fparam("H_PIT_FB_HZ", 2.32, 0.5, 20, "pitch flap-body mode frequency for the feed-forward [Hz]"),
    fparam("H_PIT_FB_ZETA", 0.6, 0, 2, "pitch flap-body mode damping ratio for the feed-forward"),
    fparam("H_YAW_TAU", 0.3, 0, 2, "yaw-rate response time constant for the feed-forward [s]"),
    fparam("MC_DTERM_CUTOFF", 60.0, 5, 150, "low-pass cut-off of the rate D terms [Hz]"),
    fparam("H_RAT_I_FRZ", 5.0, 0, 1000, "roll/pitch rate integrators hold while the shaped attitude target "
           "turns faster than this [deg/s]"),
    fparam("MC_ROLLRATE_MAX", 200.0, 10, 720, "roll-rate limit [deg/s]"),
    fparam("MC_PITCHRATE_MAX", 200.0, 10, 720, "pitch-rate limit [deg/s]"),
    fparam("MC_YAWRATE_MAX", 120.0, 10, 720, "yaw-rate limit [deg/s]"),
    # --- attitude loop (400 Hz): quaternion error P on an input-shaped target ----------------------
    fparam("MC_ROLL_P", 6.0, 0, 20, "roll angle error -> roll rate [1/s]"),
    fparam("MC_PITCH_P", 4.0, 0, 20, "pitch angle error -> pitch rate [1/s]"),
    fparam("MC_YAW_P", 3.0, 0, 20, "heading error -> yaw rate [1/s]"),
    fparam("ATC_INPUT_TC", 0.13, 0.01, 1, "attitude input shaping time constant [s]"),
    fparam("ATC_ACCEL_R_MAX", 1100.0, 0, 10000, "shaped roll acceleration limit [deg/s^2], 0 = none"),
    fparam("ATC_ACCEL_P_MAX", 1100.0, 0, 10000, "shaped pitch acceleration limit [deg/s^2], 0 = none"),
    fparam("ATC_ACCEL_Y_MAX", 270.0, 0, 10000, "shaped yaw acceleration limit [deg/s^2], 0 = none"),
    fparam("MPC_YAWRAUTO_MAX", 60.0, 5, 360, "yaw-rate limit of heading changes in flight [deg/s]"),
    # The tail rotor pushes the helicopter left; a disc tilted right by the trim roll cancels it
    # (X-Cell trim: 4.5 deg), so the velocity integrator need not carry it.
    fparam("ATC_HOVR_ROL_TRM", 4.5, -10, 10, "hover roll trim added in flight [deg]"),
    # --- horizontal position and velocity (100 Hz) ------------------------------------------------
    fparam("MPC_XY_P", 1.0, 0, 5, "position error -> velocity [1/s]"),
    fparam("MPC_XY_VEL_P_ACC", 3.0, 0, 10, "velocity error -> acceleration [1/s]"),
    fparam("MPC_XY_VEL_I_ACC", 0.6, 0, 10, "velocity integral gain [1/s^2]"),
    fparam("MPC_XY_VEL_D_ACC", 0.2, 0, 5, "velocity derivative gain [-]"),
    fparam("MPC_XY_VEL_I_LIM", 3.0, 0, 10, "velocity integrator limit [m/s^2]"),
    fparam("MPC_ACC_HOR_MAX", 5.0, 0.5, 15, "horizontal acceleration command limit [m/s^2]"),
    fparam("MPC_ACC_HOR", 2.5, 0.5, 10, "acceleration of planned horizontal trajectories [m/s^2]"),
    fparam("MPC_ACC_UP_MAX", 2.0, 0.5, 10, "acceleration of planned climbs (take-off) [m/s^2]"),
    fparam("MPC_TILTMAX_AIR", 30.0, 5, 60, "maximum lean angle in flight [deg]"),
    # --- vertical: altitude -> climb rate -> collective (100 Hz) ------------------------------------
    fparam("MPC_Z_P", 1.0, 0, 5, "altitude error -> climb rate [1/s]"),
    fparam("MPC_Z_VEL_P_ACC", 4.0, 0, 20, "climb-rate error -> vertical acceleration [1/s]"),
    fparam("MPC_Z_VEL_I_ACC", 2.0, 0, 20, "climb-rate integral gain [1/s^2]"),
    fparam("MPC_Z_VEL_I_LIM", 5.0, 0, 15, "climb-rate integrator limit [m/s^2]"),
    fparam("MPC_Z_VEL_MAX_UP", 2.5, 0.5, 8, "maximum climb rate [m/s]"),
    fparam("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4, "maximum descent rate [m/s]"),
    fparam("PLD_HACC_RAD", 0.3, 0.05, 5.0, "precision land: horizontal error below which to descend [m]"),
    fparam("MPC_LAND_SPEED", 0.5, 0.2, 2, "landing descent rate when the setpoint gives none [m/s]"),
    fparam("MPC_LAND_CRWL", 0.3, 0.1, 1, "descent rate for the last metre of a landing [m/s]"),
    fparam("H_LAND_SLOW_ALT", 1.0, 0.2, 5, "height above the landing surface where the descent slows [m]"),
    # --- collective -------------------------------------------------------------------------------
    fparam("H_COL_HOVER", 0.464, 0.1, 0.9, "hover collective (learned in flight) [-1..1]"),
    iparam("H_HOVER_LEARN", 1, 0, 2, "hover-collective learning: 0 off, 1 learn, 2 learn and save on disarm"),
    fparam("H_HOVER_TC", 10.0, 1, 60, "hover-collective learning time constant [s]"),
    # Linear thrust model T = W (c - c0) / (c_hover - c0) for the acceleration -> collective map and
    # the tilt boost; c0 is where the hover slope (233 N per unit, inflow included) meets zero thrust.
    fparam("H_COL_ZERO_THRST", 0.11, -0.5, 0.5, "zero-thrust collective of the linear thrust model [-1..1]"),
    # Offboard SET_ATTITUDE_TARGET thrust (PX4's normalised collective thrust 0..1) -> collective on the
    # same linear model: thrust 0 -> H_COL_ZERO_THRST, MPC_THR_HOVER -> the (learned) hover collective.
    fparam("MPC_THR_HOVER", 0.5, 0.1, 0.8, "normalised thrust of a hover (offboard attitude and rate "
           "setpoints): thrust T gives T / MPC_THR_HOVER times the hover lift"),
    fparam("H_COL_MIN", -0.3, -1, 0.5, "minimum collective in flight [-1..1]"),
    fparam("H_COL_MAX", 0.95, 0.5, 1, "maximum collective [-1..1]"),
    fparam("H_COL_LAND_MIN", 0.0, -1, 0.5, "collective on the ground and after touchdown (~zero thrust) [-1..1]"),
    fparam("H_COL_SLEW", 3.0, 0.2, 50, "collective slew-rate limit [units/s]"),
    # --- tail rotor feed-forward: torque balance l_tr T_tail = Q_main; fitted to the plant's
    # static torque curve over collective 0.2..0.9 as pedal = H_YAW_TRIM + H_COL2YAW |c - c0|^1.5.
    fparam("H_COL2YAW", 0.68, -5, 5, "collective -> pedal feed-forward gain"),
    fparam("H_YAW_TRIM", 0.137, -1, 1, "pedal at zero-thrust collective (profile torque) [-1..1]"),
    # --- rotor speed ------------------------------------------------------------------------------
    fparam("H_RSC_SETPOINT", 1.0, 0.5, 1.1, "governor head-speed set-point, fraction of nominal"),
    fparam("H_RUNUP_TIME", 6.0, 0, 60, "time after arming until the rotor counts as at speed [s] "
           "(longer than the ESC's 5 s soft start; there is no RPM sensor)"),
    # --- ground handling, take-off and land detector ----------------------------------------------
    fparam("H_RAT_I_LEAK", 8.0, 0, 100, "rate-integrator leak toward 0 while on the ground [1/s]"),
    fparam("H_TKOFF_HGT", 0.4, 0.1, 3, "height above the take-off point that ends 'landed' [m]"),
    fparam("H_LAND_VZ", 0.2, 0.05, 1, "land detector: |climb rate| below this [m/s]"),
    fparam("H_LAND_COL_FRAC", 0.4, 0, 0.9, "land detector: thrust below this fraction of hover"),
    fparam("H_LAND_DET_T", 0.5, 0.1, 5, "land detector: conditions held this long [s]"),
    fparam("H_LAND_COL_RATE", 0.8, 0.05, 5, "collective let-down once on the ground in a landing [units/s]"),
    fparam("COM_DISARM_LAND", 2.0, 0, 60, "disarm this long after an automatic landing [s], 0 = never"),
    iparam("H_OUTER_DIV", 8, 1, 16, "the navigator and the position/velocity/altitude loops run every Nth "
           "rate-loop cycle (8: 50 Hz, reference 7.6: 50-100 Hz)"),
]
