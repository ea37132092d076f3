"""The skid-steer rover's parameter table. PX4 rover names (RO_*, PP_*, RD_*) where PX4 has them;
the identified vehicle model used for feed-forward has the UGV_ prefix."""
from ..params import COMMON_PARAMS, fparam, iparam

ROVER_PARAMS = [p for p in COMMON_PARAMS if p.name not in ("MPC_XY_CRUISE", "NAV_ACC_RAD")] + [
    fparam("MPC_XY_CRUISE", 2.0, 0.1, 5.0, "mission cruise speed [m/s]"),
    fparam("NAV_ACC_RAD", 1.0, 0.05, 50, "waypoint acceptance radius [m]"),
    fparam("COM_DISARM_LAND", 2.0, 0, 60, "disarm this long after Return mode brought the rover home [s], 0 = never"),
    fparam("RTL_LAND_DELAY", 0.0, -1, 300, "after Return: -1 stays armed at home (PX4: 'in air'), else counts as landed"),
    fparam("RO_SPEED_LIM", 4.5, 0.1, 5.0, "maximum ground speed [m/s]"),
    fparam("RO_ACCEL_LIM", 1.0, 0.1, 7.0, "acceleration limit [m/s^2]"),
    fparam("RO_DECEL_LIM", 1.5, 0.1, 4.0, "deceleration limit [m/s^2]"),
    fparam("RO_YAW_RATE_LIM", 90.0, 5, 360, "yaw-rate limit [deg/s]"),
    fparam("RO_YAW_ACCEL_LIM", 120.0, 5, 1000, "yaw-acceleration limit [deg/s^2]"),
    fparam("RO_YAW_P", 4.0, 0, 20, "heading error -> yaw-rate setpoint [1/s]"),
    fparam("RO_YAW_RATE_P", 20.0, 0, 50, "yaw-rate error -> yaw acceleration [1/s]"),
    fparam("RO_YAW_RATE_I", 4.0, 0, 50, "yaw-rate integral gain [1/s^2]"),
    fparam("RO_SPEED_P", 3.0, 0, 50, "speed error -> acceleration [1/s]"),
    fparam("RO_SPEED_I", 1.0, 0, 50, "speed integral gain [1/s^2]"),
    fparam("PP_LOOKAHD_GAIN", 0.6, 0.1, 10, "pure-pursuit lookahead per speed [s]"),
    fparam("PP_LOOKAHD_MIN", 1.0, 0.1, 20, "minimum lookahead distance [m]"),
    fparam("PP_LOOKAHD_MAX", 8.0, 0.1, 50, "maximum lookahead distance [m]"),
    fparam("RD_TRANS_DRV_TRN", 60.0, 5, 180, "heading error above which the rover stops to turn [deg]"),
    fparam("RD_WHEEL_TRACK", 0.88, 0.1, 3, "wheel track (full) [m]"),
    fparam("UGV_MASS", 12.247, 1, 200, "vehicle mass for feed-forward [kg]"),
    fparam("UGV_YAW_INERTIA", 1.036, 0.01, 100, "yaw inertia for feed-forward [kg m^2]"),
    fparam("UGV_WHEELBASE", 0.49, 0.05, 3, "longitudinal wheel spacing [m]"),
    fparam("UGV_DRAG_MU", 0.5, 0, 2, "tyre drag coefficient (Coulomb)"),
    fparam("UGV_THR_A", 5.5, 0, 100, "thrust curve F = A u^2 + B u + C [N]"),
    fparam("UGV_THR_B", 30.0, 0, 500, "thrust curve linear term [N]"),
    fparam("UGV_THR_C", 1.52, 0, 50, "thrust curve constant [N]"),
    fparam("UGV_TOP_SPEED", 5.0, 0.5, 20, "speed at full throttle [m/s]"),
    iparam("UGV_REVERSIBLE", 0, 0, 1, "thrusters can reverse"),
    iparam("UGV_NAV_DIV", 5, 1, 50, "the navigator runs every Nth 50 Hz control cycle (5: 10 Hz, as PX4's "
           "navigator; the speed, heading and track loops run every cycle)"),
]
