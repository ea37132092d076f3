/* The narrow interface between an autopilot's compiled loop and the plant it hosts in-process.
 *
 * Owned by bridge: the plant library (bridge/plants) fills a coop_plant; the autopilot's loop
 * (firmware_sim/c) only calls through it. Nothing else of the plant is visible to the autopilot.
 *
 *   step(ctx, controls, dt)    advance the physics by dt [s] holding the actuator outputs
 *                              (normalised, DESIGN section 3: heli 0..4, UGV 0..3)
 *   sense(ctx, dt, sample)     what the vehicle's IMU, magnetometer and barometer read now, for a
 *                              sensor period of dt: COOP_SENSE_N values in the order below
 *   truth(ctx, truth)          the ground truth now (COOP_TRUTH_N values): for the autopilot's
 *                              debugging estimator (SITL_EST_TRUTH) only
 */
#ifndef COOP_PLANT_ABI_H
#define COOP_PLANT_ABI_H

#define COOP_PLANT_ABI_VERSION 1

enum {
    COOP_SENSE_AX, COOP_SENSE_AY, COOP_SENSE_AZ,      /* specific force, body FRD [m/s^2] */
    COOP_SENSE_GX, COOP_SENSE_GY, COOP_SENSE_GZ,      /* body rates [rad/s] */
    COOP_SENSE_MX, COOP_SENSE_MY, COOP_SENSE_MZ,      /* magnetic field, body [gauss] */
    COOP_SENSE_PRESSURE_HPA, COOP_SENSE_PRESSURE_ALT_M, COOP_SENSE_TEMPERATURE_C,
    COOP_SENSE_N
};

/* Ground truth (SI, NED about the world's home). */
enum {
    COOP_T_PN, COOP_T_PE, COOP_T_PD, COOP_T_VN, COOP_T_VE, COOP_T_VD,
    COOP_T_QW, COOP_T_QX, COOP_T_QY, COOP_T_QZ,             /* body -> NED */
    COOP_T_WP, COOP_T_WQ, COOP_T_WR,                         /* body rates */
    COOP_T_FX, COOP_T_FY, COOP_T_FZ,                         /* specific force, body (accelerometer) */
    COOP_T_SOC, COOP_T_BATTERY_V, COOP_T_BATTERY_A, COOP_T_ON_GROUND,
    COOP_TRUTH_N
};

typedef struct coop_plant {
    int version;                 /* COOP_PLANT_ABI_VERSION */
    void *ctx;
    void (*step)(void *ctx, const double *controls, double dt);
    void (*sense)(void *ctx, double dt, double *sample);
    void (*truth)(void *ctx, double *truth);
} coop_plant;

#endif
