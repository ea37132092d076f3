/* The helicopter's outer loops (firmware_sim/heli/control.py describes the cascade): position ->
 * velocity -> acceleration -> lean angles, altitude -> climb rate -> collective, heading, and the
 * detectors of take-off, touchdown and the hover collective. They run every H_OUTER_DIV cycles on a
 * setpoint Python has already sanitised into numbers (NaN: not given). Python's min/max and float
 * modulo are reproduced where they decide. */
#include <math.h>

#include "kernels.h"
#include "pymath.h"

static double clamp(double x, double lo, double hi) { return py_min(py_max(x, lo), hi); }
static double or_zero(double x) { return x != x ? 0.0 : x; }         /* `x or 0.0` of an optional value */

/* Armed on the ground: level skids, collective at the ground stop, integrators held. */
static void ground(double *o, double *s, const double *og, const double *est)
{
    o[O_MODE] = OM_GROUND;
    o[O_LANDED] = 1.0;
    o[O_FLYING] = 0.0;
    o[O_LAND_MAYBE] = 0.0;
    o[O_LAND_TIMER] = 0.0;
    double down = est[EST_POS + 2], g = o[O_GROUND_DOWN];
    o[O_GROUND_DOWN] = g != g ? down : g + 0.05 * (down - g);      /* follows a moving deck */
    o[O_HOLD] = o[O_HOLD + 1] = o[O_HOLD + 2] = NAN;
    o[O_HOLD_YAW] = NAN;
    o[O_VZ_INT] = 0.0;
    o[O_VEL_INT] = o[O_VEL_INT + 1] = 0.0;
    o[O_VEL_ERR_PREV] = o[O_VEL_ERR_PREV + 1] = NAN;
    s[S_ATT_ROLL] = 0.0;
    s[S_ATT_PITCH] = 0.0;
    s[S_ATT_YAW] = est[EST_EULER + 2];
    s[S_YAW_RATE_FF] = 0.0;
    s[S_COLLECTIVE_CMD] = og[OG_COL_LAND_MIN];
    o[O_SAT_TILT] = o[O_SAT_COL_HIGH] = 0.0;
    o[O_SAT_COL_LOW] = 1.0;
}

static void touchdown(double *o, const double *pos)
{
    o[O_LANDED] = 1.0;
    o[O_FLYING] = 0.0;
    o[O_LAND_MAYBE] = 0.0;
    o[O_LAND_TIMER] = 0.0;
    o[O_GROUND_DOWN] = pos[2];
    o[O_VZ_INT] = 0.0;
    o[O_VEL_INT] = o[O_VEL_INT + 1] = 0.0;
}

void coop_heli_outer(double *o, double *s, const double *og, const double *est, const double *sp, double dt)
{
    int sat_roll = (int)s[S_SAT], sat_pitch = (int)s[S_SAT + 1];   /* the inner loops', as of their last cycle */
    const double *pos = est + EST_POS, *vel = est + EST_VEL;
    double yaw = est[EST_EULER + 2];
    if (o[O_GROUND_DOWN] != o[O_GROUND_DOWN])
        o[O_GROUND_DOWN] = pos[2];
    int kind = (int)sp[HSP_KIND];
    if (kind == OM_GROUND || s[S_SPOOLED] == 0.0 || (kind == OM_LAND && o[O_LANDED] != 0.0)) {
        ground(o, s, og, est);
        return;
    }
    o[O_MODE] = kind;
    if (o[O_LANDED] != 0.0 && o[O_FLYING] != 0.0)      /* was flying, touched down in a trajectory */
        o[O_FLYING] = 0.0;
    /* ---- targets: an axis with neither position nor velocity holds where it lost both ---- */
    double tgt[3], vff[3], acc_ff[3], yaw_sp = sp[HSP_YAW], yaw_rate_ff;
    if (kind == OM_LAND) {
        double surface = sp[HSP_TARGET + 2];
        if (surface != surface)
            surface = o[O_GROUND_DOWN];
        double rate = py_min(py_max(sp[HSP_DESCENT_RATE], 0.05), og[OG_VZ_DN]);
        if (surface - pos[2] < og[OG_LAND_SLOW_ALT])  /* last metre: slow down for the touchdown */
            rate = py_min(rate, og[OG_LAND_CRAWL]);
        tgt[0] = sp[HSP_TARGET];
        tgt[1] = sp[HSP_TARGET + 1];
        tgt[2] = NAN;
        vff[0] = sp[HSP_VEL];
        vff[1] = sp[HSP_VEL + 1];
        vff[2] = rate;
        acc_ff[0] = acc_ff[1] = acc_ff[2] = 0.0;
        yaw_rate_ff = 0.0;
    } else {
        for (int i = 0; i < 3; i++) {
            tgt[i] = sp[HSP_TARGET + i];
            vff[i] = sp[HSP_VEL + i];
            acc_ff[i] = sp[HSP_ACC + i];
        }
        yaw_rate_ff = sp[HSP_YAW_RATE];
    }
    for (int i = 0; i < 3; i++) {
        int given = tgt[i] == tgt[i] || vff[i] == vff[i];
        if (given)
            o[O_HOLD + i] = NAN;
        else if (o[O_HOLD + i] != o[O_HOLD + i])
            o[O_HOLD + i] = pos[i];
        if (!given)
            tgt[i] = o[O_HOLD + i];
    }
    int landed = o[O_LANDED] != 0.0;
    if (landed) {                                     /* on the skids: nothing horizontal yet */
        tgt[0] = tgt[1] = NAN;
        vff[0] = vff[1] = 0.0;
        acc_ff[0] = acc_ff[1] = 0.0;
    }
    int land_maybe = o[O_LAND_MAYBE] != 0.0;
    /* ---- vertical: altitude -> climb rate -> acceleration -> collective ---- */
    double vz_sp = tgt[2] == tgt[2] ? og[OG_K_Z] * (tgt[2] - pos[2]) + or_zero(vff[2]) : or_zero(vff[2]);
    vz_sp = clamp(vz_sp, -og[OG_VZ_UP], og[OG_VZ_DN]);
    double zkp = og[OG_VZ_P], zki = og[OG_VZ_I], z_ilim = og[OG_VZ_I_LIM];
    double vz_err = vz_sp - vel[2];
    if (!landed && !land_maybe) {
        if (!((o[O_SAT_COL_HIGH] != 0.0 && vz_err < 0.0) || (o[O_SAT_COL_LOW] != 0.0 && vz_err > 0.0)))
            o[O_VZ_INT] = clamp(o[O_VZ_INT] + zki * vz_err * dt, -z_ilim, z_ilim);
    }
    double az_sp = zkp * vz_err + o[O_VZ_INT] + acc_ff[2];          /* NED down acceleration */
    /* ---- horizontal: position -> velocity -> acceleration ---- */
    double vn_sp = or_zero(vff[0]) + (tgt[0] == tgt[0] ? og[OG_K_XY] * (tgt[0] - pos[0]) : 0.0);
    double ve_sp = or_zero(vff[1]) + (tgt[1] == tgt[1] ? og[OG_K_XY] * (tgt[1] - pos[1]) : 0.0);
    double speed = sqrt(vn_sp * vn_sp + ve_sp * ve_sp);
    if (speed > og[OG_VXY_MAX]) {
        vn_sp *= og[OG_VXY_MAX] / speed;
        ve_sp *= og[OG_VXY_MAX] / speed;
    }
    double kp = og[OG_VXY_P], ki = og[OG_VXY_I], kd = og[OG_VXY_D], i_lim = og[OG_VXY_I_LIM];
    double en = vn_sp - vel[0], ee = ve_sp - vel[1];
    double *vd = o + O_VEL_D, *vi = o + O_VEL_INT;
    if (o[O_VEL_ERR_PREV] == o[O_VEL_ERR_PREV] && dt > 0.0) {
        double a = dt / (dt + 1.0 / (2.0 * PI * 5.0));              /* 5 Hz D filter, as ArduPilot's PSC D */
        vd[0] += a * ((en - o[O_VEL_ERR_PREV]) / dt - vd[0]);
        vd[1] += a * ((ee - o[O_VEL_ERR_PREV + 1]) / dt - vd[1]);
    }
    o[O_VEL_ERR_PREV] = en;
    o[O_VEL_ERR_PREV + 1] = ee;
    int freeze_xy = landed || land_maybe || o[O_SAT_TILT] != 0.0 || o[O_SAT_COL_HIGH] != 0.0 || sat_roll || sat_pitch;
    if (!freeze_xy) {
        vi[0] = clamp(vi[0] + ki * en * dt, -i_lim, i_lim);
        vi[1] = clamp(vi[1] + ki * ee * dt, -i_lim, i_lim);
    }
    double an_sp = kp * en + vi[0] + kd * vd[0] + acc_ff[0];
    double ae_sp = kp * ee + vi[1] + kd * vd[1] + acc_ff[1];
    double acc = sqrt(an_sp * an_sp + ae_sp * ae_sp);
    if (acc > og[OG_ACC_HOR_MAX]) {
        an_sp *= og[OG_ACC_HOR_MAX] / acc;
        ae_sp *= og[OG_ACC_HOR_MAX] / acc;
    }
    if (landed || land_maybe)
        an_sp = ae_sp = 0.0;
    /* ---- heading ---- */
    if (yaw_sp != yaw_sp) {
        if (o[O_HOLD_YAW] != o[O_HOLD_YAW])
            o[O_HOLD_YAW] = yaw;
        if (yaw_rate_ff != 0.0)
            o[O_HOLD_YAW] = wrap_pi(o[O_HOLD_YAW] + yaw_rate_ff * dt);
        yaw_sp = o[O_HOLD_YAW];
    } else {
        o[O_HOLD_YAW] = NAN;
    }
    if (landed) {
        yaw_sp = yaw;                                 /* no pirouette on the skids */
        yaw_rate_ff = 0.0;
    }
    /* ---- acceleration -> lean angles, resolved in the heading the helicopter HAS (resolved in the
     * heading it is asked to turn to, the disc would push the wrong way for as long as the turn lasts) */
    double cy = cos(yaw), sy = sin(yaw);
    double a_fwd = cy * an_sp + sy * ae_sp;
    double a_rgt = -sy * an_sp + cy * ae_sp;
    double lift = GRAVITY - az_sp;                    /* specific force the disc must give, up */
    if (lift < 0.2 * GRAVITY)
        lift = 0.2 * GRAVITY;                         /* never command a dive to get a push down */
    double pitch = atan(-a_fwd / lift);
    double roll = atan(a_rgt * cos(pitch) / lift);
    double tilt_max = og[OG_TILT_MAX];
    double tilt = sqrt(roll * roll + pitch * pitch);
    o[O_SAT_TILT] = tilt > tilt_max;
    if (tilt > tilt_max) {
        roll *= tilt_max / tilt;
        pitch *= tilt_max / tilt;
    }
    double hover = o[O_HOVER_COL], col_zero = og[OG_COL_ZERO];
    double collective = s[S_COLLECTIVE];
    /* Take-off: the hover roll trim comes in with the thrust, so the disc is tilted right as the skids
     * unload instead of the tail rotor dragging the helicopter left. */
    double scale = (landed || land_maybe) ? clamp((collective - col_zero) / py_max(hover - col_zero, 0.05), 0.0, 1.0)
                                          : 1.0;
    roll += og[OG_ROLL_TRIM] * scale;
    int att_override = sp[HSP_ATT_OVERRIDE] != 0.0;
    if (att_override) {
        roll = sp[HSP_OVERRIDE];
        pitch = sp[HSP_OVERRIDE + 1];
        yaw_sp = sp[HSP_OVERRIDE + 2] == sp[HSP_OVERRIDE + 2] ? sp[HSP_OVERRIDE + 2] : yaw;
        yaw_rate_ff = 0.0;
        vi[0] *= 1.0 - py_min(dt, 1.0);
        vi[1] *= 1.0 - py_min(dt, 1.0);
    }
    s[S_ATT_ROLL] = roll;
    s[S_ATT_PITCH] = pitch;
    s[S_ATT_YAW] = yaw_sp;
    s[S_YAW_RATE_FF] = yaw_rate_ff;
    /* ---- collective: linear thrust model about the hover point, boosted for the actual tilt ---- */
    double qx = est[EST_Q + 1], qy = est[EST_Q + 2];
    double cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy);           /* R33: body z vs vertical */
    if (cos_tilt < 0.5)
        cos_tilt = 0.5;
    double col = col_zero + (hover - col_zero) * lift / (GRAVITY * cos_tilt);
    double col_lo = og[OG_COL_MIN];
    if (land_maybe) {
        /* On the skids in a landing: let the collective down instead of waiting for the integrator;
         * the climb integrator follows so a bounce resumes the loop smoothly. */
        col = py_min(s[S_COLLECTIVE_CMD] - og[OG_LAND_COL_RATE] * dt, col);
        col_lo = og[OG_COL_LAND_MIN];
    }
    double col_hi = og[OG_COL_MAX];
    o[O_SAT_COL_LOW] = col <= col_lo;
    o[O_SAT_COL_HIGH] = col >= col_hi;
    col = col < col_lo ? col_lo : (col > col_hi ? col_hi : col);
    if (land_maybe) {
        double lift_now = (col - col_zero) * GRAVITY * cos_tilt / py_max(hover - col_zero, 0.05);
        o[O_VZ_INT] = clamp(GRAVITY - lift_now - zkp * vz_err, -z_ilim, z_ilim);
    }
    s[S_COLLECTIVE_CMD] = col;
    /* ---- diagnostics ---- */
    for (int i = 0; i < 3; i++)
        o[O_POS_SP + i] = tgt[i] == tgt[i] ? tgt[i] : pos[i];
    o[O_VEL_SP] = vn_sp;
    o[O_VEL_SP + 1] = ve_sp;
    o[O_VEL_SP + 2] = vz_sp;
    o[O_ACC_SP] = an_sp;
    o[O_ACC_SP + 1] = ae_sp;
    o[O_ACC_SP + 2] = az_sp;
    /* ---- detectors: take-off, touchdown, hover learning ---- */
    double vz = vel[2];
    if (landed) {
        double height = o[O_GROUND_DOWN] - pos[2];
        double tkoff = og[OG_TKOFF_HGT];
        if (height > tkoff || (height > 0.5 * tkoff && vz < -0.3)) {
            o[O_LANDED] = 0.0;
            o[O_FLYING] = 1.0;
            o[O_VZ_INT] = clamp(-(collective - hover) * GRAVITY / py_max(hover - col_zero, 0.05), -z_ilim, z_ilim);
        }
        return;
    }
    /* Skids on the ground in a landing: the descent had been established and has stopped although
     * it is still commanded. */
    double crawl = og[OG_LAND_CRAWL], land_vz = og[OG_LAND_VZ];
    int descending_cmd = vz_sp > 0.5 * crawl;
    double slow = py_min(vz_sp, crawl);
    if (kind != OM_LAND || !descending_cmd)
        o[O_DESCENT_TIME] = 0.0;
    else if (vz > 0.7 * slow)
        o[O_DESCENT_TIME] += dt;
    if (o[O_DESCENT_TIME] > 0.5 && vz < 0.5 * slow)
        o[O_LAND_MAYBE] = 1.0;
    else if (vz > 2.0 * land_vz || !descending_cmd)
        o[O_LAND_MAYBE] = 0.0;
    double thrust_frac = (collective - col_zero) / py_max(hover - col_zero, 0.05);
    if (fabs(vz) < land_vz && thrust_frac < og[OG_LAND_COL_FRAC]) {
        o[O_LAND_TIMER] += dt;
        if (o[O_LAND_TIMER] >= og[OG_LAND_DET_T])
            touchdown(o, pos);
    } else {
        o[O_LAND_TIMER] = 0.0;
    }
    if (og[OG_HOVER_LEARN] != 0.0 && o[O_LAND_MAYBE] == 0.0 && fabs(or_zero(vff[2])) < 0.05 && fabs(vz) < 0.6
        && !att_override && sp[HSP_RATE_OVERRIDE] == 0.0) {
        double roll_now = est[EST_EULER], pitch_now = est[EST_EULER + 1];
        if (fabs(roll_now - og[OG_ROLL_TRIM]) < 5 * DEG && fabs(pitch_now) < 5 * DEG) {
            double learned = hover + dt / (dt + og[OG_HOVER_TC]) * (collective - hover);
            o[O_HOVER_COL] = clamp(learned, 0.1, 0.9);
        }
    }
}
