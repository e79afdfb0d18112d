/* two_mass_mechanics: the flexible joint of two_mass (fmus/common/two_mass_physics.h) without its
 * controller.  The torque input is held over each communication step, integrated by the same exact
 * zero-order-hold step per Ts as in two_mass; the outputs follow from the state alone. */
#include <string.h>

#include "cosim_fmu.h"
#include "two_mass_physics.h"

int model_initialize(Instance *m) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    double B[4];
    two_mass_system(p->J_m, p->J_a, p->k, p->d, p->f_m, p->k_u, p->r_g, s->A, B);
    if (two_mass_discretize(s->A, B, p->Ts, s->Ad, s->Bd)) {
        inst_log(m, ST_ERROR, "logStatusError", "cannot discretize the two-mass model");
        return ST_ERROR;
    }
    memset(s->x, 0, sizeof s->x);
    return ST_OK;
}

void model_outputs(Instance *m) {
    ModelData *p = &m->d;
    p->motor_angle = p->s.x[0];
    p->arm_angle = p->s.x[2];
    p->arm_acceleration = two_mass_arm_acceleration(p->s.A, p->s.x);
}

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    long n = inst_samples_per_step(m, h, p->Ts);
    if (n < 0) return ST_ERROR;
    for (long j = 0; j < n; j++) two_mass_advance(p->s.Ad, p->s.Bd, p->s.x, p->torque);
    return ST_OK;
}
