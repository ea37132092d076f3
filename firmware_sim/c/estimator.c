/* The estimator's per-sample arithmetic (firmware_sim/estimator.py describes the filters):
 * attitude alignment, the complementary (Mahony) attitude filter, the position/velocity Kalman
 * prediction with the barometer's height correction, and the history late GPS fixes use. */
#include <math.h>

#include "kernels.h"

#define GRAVITY 9.80665
#define MAG_DECLINATION_RAD 0.13264502315156904   /* 7.6 deg: Denver; the bridge's field model agrees */
#define BARO_VARIANCE_M2 (0.2 * 0.2)
#define NO_MEASUREMENT 1e6                        /* a variance that makes a measurement count for nothing */
#define ALIGN_SAMPLES 5
#define GPS_DELAY_S 0.1                           /* the GPS fix's latency: fused against the estimate of then */

/* Python's min(max(x, lo), hi) */
static double clamp(double x, double lo, double hi)
{
    if (lo > x)
        x = lo;
    return hi < x ? hi : x;
}

/* Python's max(-1.0, min(1.0, x)): NaN becomes 1 */
static double unit_clamp(double x)
{
    double m = x < 1.0 ? x : 1.0;
    return m > -1.0 ? m : -1.0;
}

int coop_mag_yaw(double mx_body, double my_body, double mz_body, double roll, double pitch, double *heading)
{
    double cr = cos(roll), sr = sin(roll), cp = cos(pitch), sp = sin(pitch);
    double mx = mx_body * cp + my_body * sr * sp + mz_body * cr * sp;
    double my = my_body * cr - mz_body * sr;
    if (mx * mx + my * my < 1e-6) {
        *heading = 0.0;
        return 0;
    }
    *heading = atan2(-my, mx) + MAG_DECLINATION_RAD;
    return 1;
}

static void euler_of(double *s)
{
    double w = s[EST_Q], x = s[EST_Q + 1], y = s[EST_Q + 2], z = s[EST_Q + 3];
    s[EST_EULER] = atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y));
    s[EST_EULER + 1] = asin(unit_clamp(2 * (w * y - z * x)));
    s[EST_EULER + 2] = atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
}

/* Level from the accelerometer, heading from the magnetometer (the first samples, at rest). */
static void align(double *s, double ax, double ay, double az, double mx, double my, double mz)
{
    double roll = atan2(-ay, -az);
    double pitch = atan2(ax, sqrt(ay * ay + az * az));
    s[EST_EULER] = roll;
    s[EST_EULER + 1] = pitch;
    s[EST_EULER + 2] = 0.0;
    double yaw;
    if (!coop_mag_yaw(mx, my, mz, roll, pitch, &yaw))
        yaw = 0.0;
    double cr = cos(roll / 2), sr = sin(roll / 2), cp = cos(pitch / 2), sp = sin(pitch / 2);
    double cy = cos(yaw / 2), sy = sin(yaw / 2);
    s[EST_Q] = cr * cp * cy + sr * sp * sy;
    s[EST_Q + 1] = sr * cp * cy - cr * sp * sy;
    s[EST_Q + 2] = cr * sp * cy + sr * cp * sy;
    s[EST_Q + 3] = cr * cp * sy - sr * sp * cy;
    s[EST_EULER + 2] = yaw;
}

/* Advance the quaternion and the gyro bias by one gyro sample, corrected toward the predicted
 * gravity direction (g minus the kinematic acceleration) and magnetic north. */
static void mahony(double *s, double gx, double gy, double gz, double ax, double ay, double az,
                   double mx, double my, double mz, double kp, double ki, double w_mag, double dt)
{
    double w = s[EST_Q], x = s[EST_Q + 1], y = s[EST_Q + 2], z = s[EST_Q + 3];
    double ex = 0.0, ey = 0.0, ez = 0.0;
    double norm_a = sqrt(ax * ax + ay * ay + az * az);
    if (0.5 * GRAVITY < norm_a && norm_a < 1.5 * GRAVITY) {
        /* Predicted direction of -(specific force) = g - a_kinematic, NED, rotated into body. */
        double gn = -s[EST_KIN_ACCEL], ge = -s[EST_KIN_ACCEL + 1], gd = GRAVITY - s[EST_KIN_ACCEL + 2];
        double gnorm = sqrt(gn * gn + ge * ge + gd * gd);
        gn = gn / gnorm;
        ge = ge / gnorm;
        gd = gd / gnorm;
        double vx = (1 - 2 * (y * y + z * z)) * gn + 2 * (x * y + w * z) * ge + 2 * (x * z - w * y) * gd;
        double vy = 2 * (x * y - w * z) * gn + (1 - 2 * (x * x + z * z)) * ge + 2 * (y * z + w * x) * gd;
        double vz = 2 * (x * z + w * y) * gn + 2 * (y * z - w * x) * ge + (1 - 2 * (x * x + y * y)) * gd;
        double sx = -ax / norm_a, sy = -ay / norm_a, sz = -az / norm_a;
        ex = sy * vz - sz * vy;
        ey = sz * vx - sx * vz;
        ez = sx * vy - sy * vx;
    }
    double heading;
    if (coop_mag_yaw(mx, my, mz, s[EST_EULER], s[EST_EULER + 1], &heading)) {
        double yaw_err = atan2(sin(heading - s[EST_EULER + 2]), cos(heading - s[EST_EULER + 2]));
        /* Yaw error about NED down, expressed in body axes (third row of R). */
        ex += 2 * (x * z - w * y) * yaw_err * w_mag;
        ey += 2 * (y * z + w * x) * yaw_err * w_mag;
        ez += (w * w - x * x - y * y + z * z) * yaw_err * w_mag;
    }
    s[EST_BIAS] -= ki * ex * dt;
    s[EST_BIAS + 1] -= ki * ey * dt;
    s[EST_BIAS + 2] -= ki * ez * dt;
    double p = gx - s[EST_BIAS], q = gy - s[EST_BIAS + 1], r = gz - s[EST_BIAS + 2];
    s[EST_OMEGA] = p;
    s[EST_OMEGA + 1] = q;
    s[EST_OMEGA + 2] = r;
    double cx = p + kp * ex, cy = q + kp * ey, cz = r + kp * ez;
    double hdt = 0.5 * dt;
    double nw = w + hdt * (-x * cx - y * cy - z * cz);
    double nx = x + hdt * (w * cx + y * cz - z * cy);
    double ny = y + hdt * (w * cy - x * cz + z * cx);
    double nz = z + hdt * (w * cz + x * cy - y * cx);
    double n = sqrt(nw * nw + nx * nx + ny * ny + nz * nz);
    s[EST_Q] = nw / n;
    s[EST_Q + 1] = nx / n;
    s[EST_Q + 2] = ny / n;
    s[EST_Q + 3] = nz / n;
    euler_of(s);
}

/* Dead-reckon position and velocity with the specific force rotated to NED (plus gravity). */
static void predict(double *s, double ax, double ay, double az, double dt)
{
    double w = s[EST_Q], x = s[EST_Q + 1], y = s[EST_Q + 2], z = s[EST_Q + 3];
    double an = (1 - 2 * (y * y + z * z)) * ax + 2 * (x * y - w * z) * ay + 2 * (x * z + w * y) * az;
    double ae = 2 * (x * y + w * z) * ax + (1 - 2 * (x * x + z * z)) * ay + 2 * (y * z - w * x) * az;
    double ad = 2 * (x * z - w * y) * ax + 2 * (y * z + w * x) * ay + (1 - 2 * (x * x + y * y)) * az + GRAVITY;
    s[EST_ACCEL_NED] = an;
    s[EST_ACCEL_NED + 1] = ae;
    s[EST_ACCEL_NED + 2] = ad;
    double half = 0.5 * dt;
    double q_acc = half * half;
    double qv = 0.35 * 0.35 * dt;          /* accel noise + attitude error as velocity random walk */
    double half_dt2 = 0.5 * dt * dt;
    double a[3] = {an, ae, ad};
    for (int i = 0; i < 3; i++) {
        s[EST_POS + i] += s[EST_VEL + i] * dt + a[i] * half_dt2;
        s[EST_VEL + i] += a[i] * dt;
        int c = EST_COV + 3 * i;
        double pp = s[c], pv = s[c + 1], vv = s[c + 2];
        s[c] = pp + 2 * dt * pv + dt * dt * vv + q_acc;
        s[c + 1] = pv + dt * vv;
        s[c + 2] = vv + qv;
    }
}

void coop_est_correct(double *s, int axis, double innov_pos, double innov_vel, double r_pos, double r_vel)
{
    int c = EST_COV + 3 * axis;
    double pp = s[c], pv = s[c + 1], vv = s[c + 2];
    /* Position measurement. */
    double sv = pp + r_pos;
    double kp = pp / sv, kv = pv / sv;
    s[EST_POS + axis] += kp * innov_pos;
    s[EST_VEL + axis] += kv * innov_pos;
    double pp1 = (1 - kp) * pp, pv1 = (1 - kp) * pv, vv1 = vv - kv * pv;
    innov_vel -= kv * innov_pos;
    /* Velocity measurement. */
    sv = vv1 + r_vel;
    kp = pv1 / sv;
    kv = vv1 / sv;
    s[EST_POS + axis] += kp * innov_vel;
    s[EST_VEL + axis] += kv * innov_vel;
    s[c] = pp1 - kp * pv1;
    s[c + 1] = pv1 - kp * vv1;
    s[c + 2] = (1 - kv) * vv1;
}

/* The barometer's height as NED down in the local frame (NaN before there is a frame). */
static double baro_down(double *s, double alt_amsl)
{
    double origin = s[EST_ORIGIN_ALT];
    if (isnan(origin))
        return NAN;
    if (isnan(s[EST_BARO_OFFSET]))
        s[EST_BARO_OFFSET] = alt_amsl - (origin - s[EST_POS + 2]);
    s[EST_BARO_ALT] = alt_amsl - s[EST_BARO_OFFSET];
    return origin - s[EST_BARO_ALT];
}

static void history_append(const double *s, double *hist, double t)
{
    int head = ((int)s[EST_HIST_HEAD] + 1) % EST_HIST_LEN;
    double *row = hist + head * EST_HIST_ROW;
    row[0] = t;
    for (int i = 0; i < 3; i++) {
        row[1 + i] = s[EST_POS + i];
        row[4 + i] = s[EST_VEL + i];
    }
    ((double *)s)[EST_HIST_HEAD] = head;
    if (s[EST_HIST_COUNT] < EST_HIST_LEN)
        ((double *)s)[EST_HIST_COUNT] += 1;
}

void coop_est_history_refresh(const double *s, double *hist)
{
    if (s[EST_HIST_COUNT] < 1)
        return;
    double *row = hist + (int)s[EST_HIST_HEAD] * EST_HIST_ROW;
    for (int i = 0; i < 3; i++) {
        row[1 + i] = s[EST_POS + i];
        row[4 + i] = s[EST_VEL + i];
    }
}

void coop_est_state_at(const double *s, const double *hist, double t, double *pos_vel)
{
    int count = (int)s[EST_HIST_COUNT], head = (int)s[EST_HIST_HEAD];
    for (int k = 0; k < count; k++) {
        const double *row = hist + ((head - k + EST_HIST_LEN) % EST_HIST_LEN) * EST_HIST_ROW;
        if (row[0] <= t + 1e-9) {
            for (int i = 0; i < 6; i++)
                pos_vel[i] = row[1 + i];
            return;
        }
    }
    for (int i = 0; i < 3; i++) {
        pos_vel[i] = s[EST_POS + i];
        pos_vel[3 + i] = s[EST_VEL + i];
    }
}

/* max(x, floor) as Python's max(x, floor) takes it (x unless floor is greater). */
static double at_least(double x, double floor)
{
    return floor > x ? floor : x;
}

/* The horizontal position moved by (d_north, d_east) with the given variance, its history too
 * (later fixes are compared with it). */
static void reset_horizontal(double *s, double *hist, double d_north, double d_east, double variance)
{
    s[EST_POS] += d_north;
    s[EST_POS + 1] += d_east;
    for (int k = 0; k < EST_HIST_LEN; k++) {
        hist[k * EST_HIST_ROW + 1] += d_north;
        hist[k * EST_HIST_ROW + 2] += d_east;
    }
    for (int axis = 0; axis < 2; axis++) {
        s[EST_COV + 3 * axis] = variance;
        s[EST_COV + 3 * axis + 1] = 0.0;
    }
}

int coop_est_gps(double *s, double *hist, double pn, double pe, double pd, double vn, double ve, double vd,
                 double eph_m, double epv_m, double gate, double now_s, int reset, double *innov_h)
{
    double past[6];
    coop_est_state_at(s, hist, now_s - GPS_DELAY_S, past);
    double r_h = at_least(eph_m, 0.3), r_v = at_least(epv_m, 0.5);
    r_h = r_h * r_h * 0.25;
    r_v = r_v * r_v * 0.25;
    double innov[3] = {pn - past[0], pe - past[1], pd - past[2]};
    double vel[3] = {vn, ve, vd};
    double ratio_n = innov[0] * innov[0] / (s[EST_COV] + r_h);
    double ratio_e = innov[1] * innov[1] / (s[EST_COV + 3] + r_h);
    int fuse_h = (ratio_e > ratio_n ? ratio_e : ratio_n) <= gate * gate;      /* Python's max() */
    innov_h[0] = innov[0];
    innov_h[1] = innov[1];
    if (!fuse_h && reset)
        reset_horizontal(s, hist, innov[0], innov[1], r_h);
    for (int axis = 0; axis < 3; axis++) {
        double r_pos = axis == 2 ? r_v * 4 : r_h;         /* vertical trusts the barometer more */
        if (axis < 2 && !fuse_h) {
            innov[axis] = 0.0;
            r_pos = NO_MEASUREMENT;
        }
        coop_est_correct(s, axis, innov[axis], vel[axis] - past[3 + axis], r_pos, 0.1 * 0.1);
    }
    return fuse_h;
}

void coop_est_sample(double *s, double *hist, const double *params, const double *m, double now_s)
{
    double dt = isnan(s[EST_T]) ? 0.01 : clamp(now_s - s[EST_T], 1e-4, 0.1);
    s[EST_T] = now_s;
    double ax = m[COOP_SENSE_AX], ay = m[COOP_SENSE_AY], az = m[COOP_SENSE_AZ];
    if (s[EST_INIT_SAMPLES] < ALIGN_SAMPLES) {
        align(s, ax, ay, az, m[COOP_SENSE_MX], m[COOP_SENSE_MY], m[COOP_SENSE_MZ]);
        s[EST_INIT_SAMPLES] += 1;
        if (!isnan(s[EST_ORIGIN_ALT]))
            predict(s, ax, ay, az, dt);
        double down = baro_down(s, m[COOP_SENSE_PRESSURE_ALT_M]);
        if (down == down)
            coop_est_correct(s, 2, down - s[EST_POS + 2], 0.0, BARO_VARIANCE_M2, NO_MEASUREMENT);
    } else {
        double kp = params[EP_KP];
        double down = baro_down(s, m[COOP_SENSE_PRESSURE_ALT_M]);
        mahony(s, m[COOP_SENSE_GX], m[COOP_SENSE_GY], m[COOP_SENSE_GZ], ax, ay, az,
               m[COOP_SENSE_MX], m[COOP_SENSE_MY], m[COOP_SENSE_MZ], kp, params[EP_KI], params[EP_W_MAG], dt);
        if (down == down) {
            predict(s, ax, ay, az, dt);
            coop_est_correct(s, 2, down - s[EST_POS + 2], 0.0, BARO_VARIANCE_M2, NO_MEASUREMENT);
        }
        s[EST_ATTITUDE_OK] = 1.0;
    }
    history_append(s, hist, now_s);
}

void coop_est_truth(double *s, const double *truth, const double *origin_ned)
{
    for (int i = 0; i < 4; i++)
        s[EST_Q + i] = truth[COOP_T_QW + i];
    euler_of(s);
    for (int i = 0; i < 3; i++) {
        s[EST_OMEGA + i] = truth[COOP_T_WP + i];
        s[EST_POS + i] = truth[COOP_T_PN + i] - origin_ned[i];
        s[EST_VEL + i] = truth[COOP_T_VN + i];
    }
    s[EST_ATTITUDE_OK] = 1.0;
}
