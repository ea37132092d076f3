/* IMU, magnetometer and barometer (bridge/sensors.py, SensorSuite, lays out s): truth plus turn-on
 * biases and white noise, a random-walk baro drift. Eleven normals a sample, always, so a stream's
 * position depends only on the number of samples taken. */
#include <math.h>

#include "plantlib.h"

/* sensors.py's I_* order (coop_imu_layout lets it check the size). */
enum {
    I_ACCEL_NOISE, I_GYRO_NOISE, I_MAG_NOISE, I_BARO_NOISE, I_BARO_DRIFT,   /* sigmas */
    I_GYRO_BIAS_SIGMA, I_ACCEL_BIAS_SIGMA,
    I_GYRO_BIAS, I_ACCEL_BIAS = I_GYRO_BIAS + 3,                               /* 3 each, body */
    I_BARO_OFFSET = I_ACCEL_BIAS + 3, I_HOME_ALT, I_FIELD_NED, I_TEMPERATURE = I_FIELD_NED + 3,
    I_N
};

void coop_imu_layout(int *sizes)
{
    sizes[0] = I_N;
    sizes[1] = COOP_TRUTH_N;
    sizes[2] = COOP_SENSE_N;
}

void coop_imu_turn_on(coop_imu *imu)
{
    double *s = imu->s;
    for (int i = 0; i < 3; i++)
        s[I_GYRO_BIAS + i] = coop_rng_normal(imu->rng) * s[I_GYRO_BIAS_SIGMA];
    for (int i = 0; i < 3; i++)
        s[I_ACCEL_BIAS + i] = coop_rng_normal(imu->rng) * s[I_ACCEL_BIAS_SIGMA];
}

/* v_body = R(q)^T v_ned for a body->NED quaternion (w, x, y, z); sensors.rotate_ned_to_body. */
static void rotate_ned_to_body(const double *q, const double *v, double *out)
{
    double w = q[0], x = q[1], y = q[2], z = q[3];
    double vx = v[0], vy = v[1], vz = v[2];
    /* t = 2 * cross(-q_vec, v); v' = v + w t + cross(-q_vec, t) */
    double tx = 2.0 * (-y * vz + z * vy);
    double ty = 2.0 * (-z * vx + x * vz);
    double tz = 2.0 * (-x * vy + y * vx);
    out[0] = vx + w * tx + (-y * tz + z * ty);
    out[1] = vy + w * ty + (-z * tx + x * tz);
    out[2] = vz + w * tz + (-x * ty + y * tx);
}

void coop_imu_sample(coop_imu *imu, const double *truth, double dt, double *sample)
{
    double *s = imu->s;
    double z[11];
    for (int i = 0; i < 11; i++)
        z[i] = coop_rng_normal(imu->rng);
    double sa = s[I_ACCEL_NOISE], sg = s[I_GYRO_NOISE], sm = s[I_MAG_NOISE];
    for (int i = 0; i < 3; i++) {
        sample[COOP_SENSE_AX + i] = truth[COOP_T_FX + i] + s[I_ACCEL_BIAS + i] + z[i] * sa;
        sample[COOP_SENSE_GX + i] = truth[COOP_T_WP + i] + s[I_GYRO_BIAS + i] + z[3 + i] * sg;
    }
    double mag_body[3];
    rotate_ned_to_body(truth + COOP_T_QW, s + I_FIELD_NED, mag_body);
    for (int i = 0; i < 3; i++)
        sample[COOP_SENSE_MX + i] = mag_body[i] + z[6 + i] * sm;
    s[I_BARO_OFFSET] += z[9] * s[I_BARO_DRIFT] * sqrt(dt);
    double alt_amsl = s[I_HOME_ALT] - truth[COOP_T_PD] + s[I_BARO_OFFSET] + z[10] * s[I_BARO_NOISE];
    sample[COOP_SENSE_PRESSURE_HPA] = 1013.25 * pow(1.0 - 2.25577e-5 * alt_amsl, 5.25588);   /* ISA */
    sample[COOP_SENSE_PRESSURE_ALT_M] = alt_amsl;
    sample[COOP_SENSE_TEMPERATURE_C] = s[I_TEMPERATURE];
}
