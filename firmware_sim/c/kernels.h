/* The autopilot's compiled layer: the estimator's per-sample filters, the helicopter's inner loops,
 * and the loop that runs them against a plant hosted in this process (plant_abi.h) for every
 * sensor cycle between two runs of the Python outer layer (navigator, outer loops, services).
 *
 * State lives in caller-owned float64 arrays (numpy, held by estimator.py and heli/control.py);
 * the layouts below are exported to Python by name (layout.c). Floating point as in the plant
 * library: IEEE double, no contraction, libm, so runs are reproducible bit for bit.
 */
#ifndef COOP_KERNELS_H
#define COOP_KERNELS_H
#include <stdint.h>

#include "plant_abi.h"

/* ---- estimator state ------------------------------------------------------------------------- */
enum {
    EST_Q = 0,             /* attitude quaternion w, x, y, z (body -> NED) */
    EST_BIAS = 4,          /* gyro bias estimate */
    EST_EULER = 7,         /* roll, pitch, yaw of Q */
    EST_OMEGA = 10,        /* bias-corrected body rates */
    EST_POS = 13,          /* NED position ... */
    EST_VEL = 16,          /* ... and velocity */
    EST_COV = 19,          /* per axis (n, e, d): P_pp, P_pv, P_vv */
    EST_ACCEL_NED = 28,    /* specific force rotated to NED plus gravity: the kinematic acceleration */
    EST_KIN_ACCEL = 31,    /* NED acceleration from successive GPS velocities (attitude reference) */
    EST_T = 34,            /* time of the last sample [s]; NaN before the first */
    EST_INIT_SAMPLES = 35, /* samples used to align the attitude (5, then the filter runs) */
    EST_ATTITUDE_OK = 36,
    EST_ORIGIN_ALT = 37,   /* AMSL altitude of the local frame's origin; NaN while there is no frame */
    EST_BARO_OFFSET = 38,  /* barometer altitude minus the estimate's, fixed at the first sample; NaN before */
    EST_BARO_ALT = 39,     /* barometer altitude in the frame's datum [m AMSL] */
    EST_HIST_HEAD = 40,    /* history ring: index of the newest entry ... */
    EST_HIST_COUNT = 41,   /* ... and how many there are */
    EST_N = 42
};
/* History of (time, position, velocity), newest last, for measurements that arrive late. */
enum { EST_HIST_LEN = 64, EST_HIST_ROW = 7 };
/* Estimator parameters (from the parameter table, refreshed by Python when they change). */
enum { EP_KP, EP_KI, EP_W_MAG, EP_N };

/* One IMU/magnetometer/barometer sample (COOP_SENSE_* layout) taken at now_s. */
void coop_est_sample(double *s, double *hist, const double *params, const double *sample, double now_s);
/* The estimate at the truth (SITL_EST_TRUTH): truth in the plant's NED, origin_ned = where the
 * estimator's frame has its origin in that NED. */
void coop_est_truth(double *s, const double *truth, const double *origin_ned);
/* Kalman update of one axis by a position and a velocity innovation (r_vel huge: no velocity). */
void coop_est_correct(double *s, int axis, double innov_pos, double innov_vel, double r_pos, double r_vel);
/* (position, velocity) the estimate had at time t: the newest history entry at or before it,
 * or the current estimate when there is none. */
void coop_est_state_at(const double *s, const double *hist, double t, double *pos_vel);
/* Rewrite the newest history entry with the current estimate (after a correction at its time). */
void coop_est_history_refresh(const double *s, double *hist);
/* One GPS fix (position in the local frame's NED, velocity), fused against the estimate of
 * GPS_DELAY_S before now_s, the correction applied now. Its horizontal position passes EKF2's
 * innovation check when both axes' squared innovation is within gate^2 innovation variances; a
 * fix that fails it fuses only its velocity, and with reset set first moves the horizontal
 * position (and the history) onto the fix. Returns 1 when the horizontal position was fused;
 * innov_h gets its north and east innovation. */
int coop_est_gps(double *s, double *hist, double pn, double pe, double pd, double vn, double ve, double vd,
                 double eph_m, double epv_m, double gate, double now_s, int reset, double *innov_h);
/* Tilt-compensated magnetic heading (true north); returns 0 when the field is too weak to tell. */
int coop_mag_yaw(double mx, double my, double mz, double roll, double pitch, double *heading);

/* ---- helicopter inner loops ------------------------------------------------------------------ */
enum {
    S_SHAPED = 0,          /* roll, pitch, yaw of the shaped attitude target */
    S_SHAPED_VALID = 3,    /* 0 until the target is seeded from the estimate */
    S_SRATE = 4,           /* its Euler-angle rates */
    S_REF = 7,             /* rate reference model: rate ... */
    S_REFD = 10,           /* ... and its derivative */
    S_RATE_D = 13,         /* filtered derivative of the measured rates */
    S_PREV = 16,           /* last measured rates ... */
    S_PREV_VALID = 19,     /* ... once there is one */
    S_INT = 20,            /* rate integrators */
    S_SAT = 23,            /* roll, pitch, yaw output saturation: +1 / -1 limited in that direction */
    S_RATE_SP = 26,        /* body-rate set-point (diagnostics) */
    S_RUN_TIME = 29,       /* time since arming the rotor [s] */
    S_SPOOLED = 30,        /* 1 once the rotor counts as at speed (H_RUNUP_TIME after arming) */
    S_OUTER_DT = 31,       /* time since the outer loops last ran [s] */
    S_DT_LAST = 32,        /* cycle length the D-term filter gain was worked out for (NaN: none) */
    S_COLLECTIVE = 33,     /* collective after the slew limit */
    S_NAN_SEEN = 34,       /* set when a NaN reached an output (the outer loops clear their states) */
    /* inputs from the outer loops, held until they run again */
    S_ATT_ROLL = 35, S_ATT_PITCH = 36, S_ATT_YAW = 37, S_YAW_RATE_FF = 38,
    S_COLLECTIVE_CMD = 39,
    S_ON_GROUND = 40,      /* landed or letting down in a landing: integrators leak, no yaw loop */
    S_OVERRIDE = 41,       /* 1: body-rate set-point below instead of the attitude loop */
    S_OVERRIDE_P = 42, S_OVERRIDE_Q = 43, S_OVERRIDE_R = 44,
    S_OUT = 45,            /* outputs: lateral, longitudinal, pedal, collective */
    S_N = 49
};
enum {
    G_COL_SLEW, G_INPUT_K, G_ACC_R, G_ACC_P, G_ACC_Y, G_RMAX_P, G_RMAX_Q, G_RMAX_R, G_YAW_AUTO, G_KATT_R,
    G_KATT_P, G_KATT_Y, G_FF_C1_P, G_FF_C1_Q, G_FF_C1_R, G_FF_C2_P, G_FF_C2_Q, G_REF_W2, G_REF_2ZW,
    G_DTERM, G_I_LEAK, G_I_FREEZE, G_COL_ZERO, G_YAW_TRIM, G_COL2YAW, G_COL_LAND_MIN,
    G_RATE_PID = 26,       /* per axis (roll, pitch, yaw): P, I, D, FF, integrator limit */
    G_DTERM_CUTOFF_HZ = 41, G_RUNUP_TIME = 42, G_RSC_SETPOINT = 43,
    G_N = 44
};

/* ---- the helicopter's outer loops (heli_outer.c; firmware_sim/heli/control.py describes them) ---- */
enum {                      /* their state; NaN stands for "none" */
    O_VEL_INT = 0,          /* horizontal velocity integrator (n, e) */
    O_VEL_ERR_PREV = 2,     /* last velocity error (n, e), NaN: none */
    O_VEL_D = 4,            /* its filtered derivative */
    O_VZ_INT = 6,           /* climb-rate integrator */
    O_HOLD = 7,             /* position held on an axis that lost its target (n, e, d) */
    O_HOLD_YAW = 10,
    O_GROUND_DOWN = 11,     /* the surface stood on or taken off from (NED down) */
    O_LAND_TIMER = 12, O_LAND_MAYBE = 13, O_DESCENT_TIME = 14,
    O_FLYING = 15, O_LANDED = 16,
    O_HOVER_COL = 17,       /* the learned hover collective */
    O_SAT_TILT = 18, O_SAT_COL_LOW = 19, O_SAT_COL_HIGH = 20,
    O_MODE = 21,            /* OM_* */
    O_POS_SP = 22, O_VEL_SP = 25, O_ACC_SP = 28,     /* diagnostics */
    O_N = 31
};
enum { OM_IDLE, OM_GROUND, OM_TRAJECTORY, OM_LAND };
enum {                      /* their gains: the parameter table's values */
    OG_K_XY, OG_VXY_P, OG_VXY_I, OG_VXY_D, OG_VXY_I_LIM, OG_ACC_HOR_MAX, OG_VXY_MAX, OG_TILT_MAX,
    OG_K_Z, OG_VZ_P, OG_VZ_I, OG_VZ_I_LIM, OG_VZ_UP, OG_VZ_DN, OG_LAND_SPEED, OG_LAND_CRAWL, OG_LAND_SLOW_ALT,
    OG_HOVER_LEARN, OG_HOVER_TC, OG_COL_ZERO, OG_COL_MIN, OG_COL_MAX, OG_COL_LAND_MIN, OG_TKOFF_HGT,
    OG_LAND_VZ, OG_LAND_COL_FRAC, OG_LAND_DET_T, OG_LAND_COL_RATE, OG_ROLL_TRIM,
    OG_N
};
enum {                      /* what the outer loops fly, sanitised: NaN = not given */
    HSP_KIND,               /* OM_GROUND, OM_TRAJECTORY or OM_LAND */
    HSP_TARGET = 1,         /* n, e, d */
    HSP_VEL = 4,            /* velocity feed-forward n, e, d */
    HSP_ACC = 7,            /* acceleration feed-forward n, e, d (0 when not given) */
    HSP_YAW = 10, HSP_YAW_RATE = 11,
    HSP_DESCENT_RATE = 12,  /* land */
    HSP_ATT_OVERRIDE = 13, HSP_OVERRIDE = 14,   /* 1: roll, pitch, yaw below replace the horizontal loops */
    HSP_RATE_OVERRIDE = 17, /* 1: a body-rate override is on (no hover learning) */
    HSP_N = 18
};
/* The outer loops once (every H_OUTER_DIV cycles, dt since the last time): the attitude targets,
 * the yaw-rate feed-forward and the collective command into the inner loops' state s. */
void coop_heli_outer(double *o, double *s, const double *og, const double *est, const double *sp, double dt);

/* The start of an active cycle: the cycle length (sanitised), the D-term gain for it, the rotor's
 * run-up clock and the outer loops' elapsed time. Returns the cycle length used. */
double coop_heli_begin_cycle(double *s, double *g, double dt);
/* The inner loops for one cycle on the estimate est; outputs into s[S_OUT..]. */
void coop_heli_inner(double *s, const double *g, const double *est, double dt);

/* ---- the rover's loops (firmware_sim/rover/control.py describes them) --------------------------- */
enum {                      /* its state */
    R_SPEED_INT, R_SPEED_PREV, R_SPEED_SAT,     /* speed PI: integral, last error (NaN: none), saturated */
    R_YAW_INT, R_YAW_PREV, R_YAW_SAT,           /* yaw-rate PI */
    R_SPEED_RAMP, R_YAW_RATE_RAMP,              /* slew-limited set-points */
    R_HOLD_YAW, R_FINAL_HEADING,                /* NaN: none */
    R_CROSS_TRACK, R_ALONG_TRACK,               /* diagnostics */
    R_N
};
enum {                      /* its gains: the parameter table's values */
    RG_SPEED_LIM, RG_ACCEL_LIM, RG_DECEL_LIM, RG_YAW_RATE_LIM_DEG, RG_YAW_ACCEL_LIM_DEG, RG_YAW_P,
    RG_YAW_RATE_P, RG_YAW_RATE_I, RG_SPEED_P, RG_SPEED_I, RG_LOOKAHD_GAIN, RG_LOOKAHD_MIN, RG_LOOKAHD_MAX,
    RG_TRANS_DRV_TRN_DEG, RG_WHEEL_TRACK, RG_MASS, RG_YAW_INERTIA, RG_WHEELBASE, RG_DRAG_MU,
    RG_THR_A, RG_THR_B, RG_THR_C, RG_TOP_SPEED, RG_REVERSIBLE,
    RG_N
};
enum { RSP_IDLE, RSP_HOLD, RSP_TRACK, RSP_VELOCITY, RSP_MANUAL };
enum {                      /* a setpoint (firmware_sim/setpoint.py) as numbers; *_VALID 0: None */
    RSP_KIND, RSP_TARGET_VALID, RSP_TARGET_N, RSP_TARGET_E, RSP_ORIGIN_VALID, RSP_ORIGIN_N, RSP_ORIGIN_E,
    RSP_SPEED, RSP_STOP, RSP_NEXT_VALID, RSP_NEXT_N, RSP_NEXT_E, RSP_YAW_VALID, RSP_YAW,
    RSP_VEL_VALID, RSP_VEL_N, RSP_VEL_E, RSP_THROTTLE, RSP_STEER,
    RSP_N
};
/* One 50 Hz cycle of the rover's loops: the thruster outputs into out[0..3]. */
void coop_rover_control(double *s, const double *g, const double *est, const double *sp, double dt, double *out);

/* ---- the loop over a hosted plant --------------------------------------------------------------
 * What one autopilot's loop works on, set up once (firmware_sim/cycles.py keeps it current). */
typedef struct coop_cycles {
    const coop_plant *plant;
    double *est, *hist;
    const double *est_params;
    double *heli_s, *heli_g;        /* the helicopter's inner loops (NULL on a rover) */
    double *rover_s;                /* the rover's loops, with their gains and setpoint (NULL on a helicopter) */
    const double *rover_g, *rover_sp;
    double *controls;               /* 16: held outputs (rover, idle) or those the inner loops write */
    double *sample;                 /* COOP_SENSE_N: the last sensor sample */
    const double *truth_origin;     /* non-NULL: estimate = truth (SITL_EST_TRUTH), frame origin in its NED */
    int64_t period_us;
    double period_s;
    double first_dt;                /* the rover's loops: the first cycle's length as the autopilot saw it (begun) */
} coop_cycles;

/* n sensor cycles, the first at first_us [us of simulated time]:
 *   [active: the helicopter's inner loops / the rover's loops of cycle i] -> plant step(controls, period_s)
 *   -> sensors at the next cycle -> estimator (or the truth)
 * so it returns with the estimate of the cycle after the last one, where the Python outer layer
 * runs next. begun: the first cycle's coop_heli_begin_cycle has been done by the caller. */
void coop_run_cycles(const coop_cycles *c, int64_t first_us, int n, int active, int begun);

#endif
