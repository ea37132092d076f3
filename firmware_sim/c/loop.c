/* The loop over a plant hosted in this process: every sensor cycle between two runs of the Python
 * outer layer, with no Python in between (the reason this layer is compiled). */
#include "kernels.h"

void coop_run_cycles(const coop_cycles *c, int64_t first_us, int n, int active, int begun)
{
    const coop_plant *plant = c->plant;
    double *est = c->est, *controls = c->controls;
    double truth[COOP_TRUTH_N];
    for (int i = 0; i < n; i++) {
        int64_t now_us = first_us + i * c->period_us;
        /* as the autopilot derives a cycle's length from consecutive sensor times */
        double gap = (double)now_us * 1e-6 - (double)(now_us - c->period_us) * 1e-6;
        if (gap < 1e-4)
            gap = 1e-4;
        if (active && c->heli_s) {
            double dt = (i > 0 || !begun) ? coop_heli_begin_cycle(c->heli_s, c->heli_g, gap) : c->heli_s[S_DT_LAST];
            coop_heli_inner(c->heli_s, c->heli_g, est, dt);
            for (int k = 0; k < 4; k++)
                controls[k] = c->heli_s[S_OUT + k];
            controls[4] = c->heli_g[G_RSC_SETPOINT];
        } else if (active && c->rover_s) {
            coop_rover_control(c->rover_s, c->rover_g, est, c->rover_sp, (i == 0 && begun) ? c->first_dt : gap,
                               controls);
        }
        plant->step(plant->ctx, controls, c->period_s);
        double next_s = (double)(now_us + c->period_us) * 1e-6;
        if (c->truth_origin) {
            plant->truth(plant->ctx, truth);
            coop_est_truth(est, truth, c->truth_origin);
        } else {
            plant->sense(plant->ctx, c->period_s, c->sample);
            coop_est_sample(est, c->hist, c->est_params, c->sample, next_s);
        }
    }
}
