/* Landing decks as a helicopter sees them: the table the world gives it, extrapolated. */
#include <math.h>

#include "plantlib.h"

int coop_deck_surface(const double *decks, int n_decks, double age_s, double north, double east,
                      double *surface_down, double *surface_vel_ned, double *surface_yaw_rate)
{
    for (int i = 0; i < n_decks; i++) {
        const double *d = decks + (long)i * COOP_DECK_N;
        double speed = d[COOP_DECK_SPEED], yaw_rate = d[COOP_DECK_YAW_RATE], yaw0 = d[COOP_DECK_YAW];
        double north0 = d[COOP_DECK_NORTH], east0 = d[COOP_DECK_EAST];
        if (age_s != 0.0) {                  /* constant speed and yaw rate since the table was set */
            north0 += speed * cos(yaw0) * age_s;
            east0 += speed * sin(yaw0) * age_s;
            yaw0 += yaw_rate * age_s;
        }
        double cy = cos(yaw0), sy = sin(yaw0);
        double dn = north - north0, de = east - east0;
        double along = dn * cy + de * sy - d[COOP_DECK_OFFSET_X];
        double across = -dn * sy + de * cy;
        if (fabs(along) > d[COOP_DECK_HALF_LENGTH] || fabs(across) > d[COOP_DECK_HALF_WIDTH])
            continue;
        *surface_down = -d[COOP_DECK_HEIGHT];
        surface_vel_ned[0] = speed * cy - yaw_rate * de;      /* v_cg + omega x r */
        surface_vel_ned[1] = speed * sy + yaw_rate * dn;
        surface_vel_ned[2] = 0.0;
        *surface_yaw_rate = yaw_rate;
        return 1;
    }
    return 0;
}
