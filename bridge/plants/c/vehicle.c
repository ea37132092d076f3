/* A vehicle behind plant_abi.h: its plant's step, and its sensors sampled from the plant's truth. */
#include "plantlib.h"

static void vehicle_step(void *ctx, const double *controls, double dt)
{
    coop_vehicle *v = ctx;
    if (v->kind == COOP_KIND_HELI)
        coop_heli_step(v->plant, controls, dt);
    else
        coop_ugv_step(v->plant, controls, dt);
}

static void vehicle_truth(void *ctx, double *truth)
{
    coop_vehicle *v = ctx;
    if (v->kind == COOP_KIND_HELI)
        coop_heli_truth(v->plant, truth);
    else
        coop_ugv_truth(v->plant, truth);
}

static void vehicle_sense(void *ctx, double dt, double *sample)
{
    coop_vehicle *v = ctx;
    vehicle_truth(v, v->truth);
    coop_imu_sample(v->imu, v->truth, dt, sample);
}

void coop_vehicle_abi(coop_vehicle *v, coop_plant *abi)
{
    abi->version = COOP_PLANT_ABI_VERSION;
    abi->ctx = v;
    abi->step = vehicle_step;
    abi->sense = vehicle_sense;
    abi->truth = vehicle_truth;
}
