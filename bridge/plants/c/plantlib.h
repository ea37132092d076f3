/* The plant library: the vehicles' physics, their sensors and the wind, as plain C on caller-owned
 * arrays (numpy arrays held by the Python classes in bridge/plants and bridge/sensors.py, which
 * also give the layouts meaning). Called from Python through ctypes (bridge/plants/clib.py) and,
 * for a vehicle hosted in its autopilot's process, from the autopilot's compiled loop through
 * plant_abi.h. No allocation, no I/O, no globals: every function works on what it is given.
 *
 * Floating point: IEEE double, no contraction (-ffp-contract=off), libm for the transcendental
 * functions, so a run is bit-for-bit reproducible for a seed on any x86-64 or arm64 machine.
 */
#ifndef COOP_PLANTLIB_H
#define COOP_PLANTLIB_H
#include <stdint.h>

#include "plant_abi.h"
#include "rng.h"

/* ---- ground truth: COOP_T_* in plant_abi.h ---------------------------------------------------- */

/* ---- landing decks a helicopter may stand on ----------------------------------------------------
 * One row per deck, as its UGV was at the moment the table was set; a helicopter extrapolates it
 * over the time since (constant speed and yaw rate). */
enum {
    COOP_DECK_NORTH, COOP_DECK_EAST, COOP_DECK_YAW, COOP_DECK_SPEED, COOP_DECK_YAW_RATE,
    COOP_DECK_HEIGHT,              /* deck top above the ground [m] */
    COOP_DECK_HALF_LENGTH, COOP_DECK_HALF_WIDTH, COOP_DECK_OFFSET_X,
    COOP_DECK_N
};
/* The surface under (north, east) after age_s: 1 and (down, velocity NED, yaw rate) of the first
 * deck that covers the point, else 0 (flat ground at down 0 is the caller's default). */
int coop_deck_surface(const double *decks, int n_decks, double age_s, double north, double east,
                      double *surface_down, double *surface_vel_ned, double *surface_yaw_rate);

/* ---- wind at one vehicle (bridge/wind.py gives the layout of w) --------------------------------- */
void coop_wind_step(double *w, uint64_t *rng, double dt, double alt_agl_m, double airspeed_m_s,
                    double *wind_ned);
/* A "1 - cos" gust: one row of w's gust table. */
enum {
    COOP_GUST_START, COOP_GUST_DURATION, COOP_GUST_HOLD, COOP_GUST_PEAK_N, COOP_GUST_PEAK_E,
    COOP_GUST_PEAK_D, COOP_WIND_GUST_N
};
#define COOP_WIND_MAX_GUSTS 16
void coop_wind_gust(const double *gust, double t_s, double *velocity_ned);
double coop_wind_mean_speed(const double *w, double alt_agl_m);
/* MIL-F-8785C low altitude: (sigma_u, sigma_w, L_u, L_w) for W20 in knots. */
void coop_wind_dryden(double w20_kt, double alt_agl_m, double *sigma_scale);
/* (f11, f12, f21, f22, l11, l21, l22) of the scaled transverse filter for eps = dt / T. */
void coop_wind_second_order(double eps, double *coef);
void coop_wind_layout(int *sizes);      /* sizes of w's sections, checked by bridge/wind.py */

/* ---- helicopter (bridge/plants/heli.py, heli_physics.py) ------------------------------------------ */
typedef struct coop_heli {
    double *x;                     /* state, heli_physics.STATE_NAMES order */
    double *aux;                   /* caches, inputs that persist, diagnostics */
    const double *k;               /* constants from the parameter table */
    const double *contacts;        /* n_contacts x 3, body axes */
    int n_contacts;
    double *anchors;               /* 2 n_contacts: friction-spring stretch */
    double *delay;                 /* servo delay line, delay_capacity x 4 (lat, lon, ped, col) */
    int delay_capacity;
    double *wind;                  /* the vehicle's wind (coop_wind_step), or NULL for still air */
    uint64_t *wind_rng;
    const double *decks;           /* COOP_DECK_N per deck */
    int n_decks;
} coop_heli;

/* One world step: controls (5, sanitised here) held for dt, split into equal substeps of at most
 * 1.5 / 400 s; each substep delays the servo commands, looks up the surface in the deck table and
 * the wind, and integrates. */
void coop_heli_step(coop_heli *h, const double *controls, double dt);
/* One substep of length dt_s with the surface given by the caller (a Python surface callable):
 * the servo delay line and the wind as in coop_heli_step. */
void coop_heli_substep(coop_heli *h, const double *servo_cmd, double surface_down, double surface_vn,
                       double surface_ve, double surface_vd, double surface_yaw_rate, double dt_s);
void coop_heli_truth(const coop_heli *h, double *truth);
/* coop_heli_step's first part: dt checked (0 < dt < 1000, else 0 is returned and nothing done),
 * the controls sanitised, the throttle stored and dt split; returns the number of substeps (their
 * length is in aux, heli_physics.SPLIT_H) and writes the servo commands (4) to servo_cmd. */
int coop_heli_prepare(coop_heli *h, const double *controls, double dt, double *servo_cmd);
/* The servo delay line filled with one command for substeps of dt (also done when dt changes). */
void coop_heli_fill_servo_delay(coop_heli *h, const double *servo_cmd, double dt);
double coop_heli_ocv(const double *k, double soc);      /* pack open-circuit volts at soc */
void coop_heli_layout(int *sizes);      /* array sizes, checked by heli_physics.py */

/* ---- skid-steer UGV (bridge/plants/ugv.py) -------------------------------------------------------- */
typedef struct coop_ugv {
    double *s;                     /* state (ugv.py gives the layout) */
    const double *k;               /* constants from UgvParams */
} coop_ugv;
void coop_ugv_step(coop_ugv *u, const double *controls, double dt);
void coop_ugv_truth(const coop_ugv *u, double *truth);
void coop_ugv_deck(const coop_ugv *u, double *deck_row);     /* its deck, COOP_DECK_N values */
/* coop_deck_surface on its deck now, in one call from Python: 1 and surface = (down, velocity NED,
 * yaw rate), or 0 off the deck. */
int coop_ugv_deck_surface(const coop_ugv *u, double north, double east, double *surface);
void coop_ugv_layout(int *sizes);   /* sizes of s, k, truth, deck row: checked by ugv.py */

/* ---- IMU, magnetometer, barometer (bridge/sensors.py gives the layout of s) ------------------------ */
typedef struct coop_imu {
    double *s;
    uint64_t *rng;
} coop_imu;
/* At power-up, once: draws the turn-on biases (gyro xyz, then accel xyz) from the stream. */
void coop_imu_turn_on(coop_imu *imu);
/* One sample (COOP_SENSE_N values) of a COOP_TRUTH_N truth, for a sensor period of dt [s]. */
void coop_imu_sample(coop_imu *imu, const double *truth, double dt, double *sample);
void coop_imu_layout(int *sizes);   /* sizes of s, truth, sample: checked by sensors.py */

/* ---- a vehicle: its plant and its sensors, behind plant_abi.h ---------------------------------- */
enum { COOP_KIND_UGV = 1, COOP_KIND_HELI = 2 };
typedef struct coop_vehicle {
    int kind;
    void *plant;                   /* coop_ugv * or coop_heli * */
    coop_imu *imu;
    double truth[COOP_TRUTH_N];    /* scratch: the truth the sensors were sampled from */
} coop_vehicle;
void coop_vehicle_abi(coop_vehicle *v, coop_plant *abi);

#endif
