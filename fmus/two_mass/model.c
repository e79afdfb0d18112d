/* two_mass: the physics of eqs. (34) of Wallen et al. (2009) and the motor-angle PD controller F, both
 * from fmus/common/two_mass_physics.h (shared with the split plants two_mass_controller and
 * two_mass_mechanics). */
#include <math.h>
#include <string.h>

#include "cosim_fmu.h"
#include "two_mass_physics.h"

int model_initialize(Instance *m) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    double B[4];
    two_mass_system(p->J_m, p->J_a, p->k, p->d, p->f_m, p->k_u, p->r_g, s->A, B);
    /* The physics is linear, so one exact zero-order-hold step per controller sample. */
    if (two_mass_discretize(s->A, B, p->Ts, s->Ad, s->Bd)) {
        inst_log(m, ST_ERROR, "logStatusError", "cannot discretize the two-mass model");
        return ST_ERROR;
    }
    memset(s->x, 0, sizeof s->x);
    s->e_prev = 0.0;
    s->D = 0.0;
    return ST_OK;
}

/* One evaluation of the controller F for the current sample; `commit` advances its memory. */
static double controller(ModelData *p, int commit) {
    ModelState *s = &p->s;
    return two_mass_controller(p->K_p, p->K_d, p->T_f, p->Ts, p->r - s->x[0], &s->e_prev, &s->D, commit);
}

void model_outputs(Instance *m) {
    ModelData *p = &m->d;
    p->motor_angle = p->s.x[0];
    p->arm_angle = p->s.x[2];
    p->arm_acceleration = two_mass_arm_acceleration(p->s.A, p->s.x);
    p->motor_torque = controller(p, 0);
}

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    long n = inst_samples_per_step(m, h, p->Ts);
    if (n < 0) return ST_ERROR;
    for (long j = 0; j < n; j++) two_mass_advance(s->Ad, s->Bd, s->x, controller(p, 1));
    return ST_OK;
}
