/* two_mass_controller: controller F of two_mass (fmus/common/two_mass_physics.h) as a component of its
 * own.  Its output is the torque of the current sample, computed from the inputs r and motor_angle set
 * at that sample (direct feedthrough); a step commits that sample and holds the output until the next. */
#include <string.h>

#include "cosim_fmu.h"
#include "two_mass_physics.h"

int model_initialize(Instance *m) {
    m->d.s.e_prev = 0.0;
    m->d.s.D = 0.0;
    return ST_OK;
}

static double controller(ModelData *p, int commit) {
    return two_mass_controller(p->K_p, p->K_d, p->T_f, p->Ts, p->r - p->motor_angle, &p->s.e_prev, &p->s.D,
                               commit);
}

void model_outputs(Instance *m) {
    m->d.torque = controller(&m->d, 0);
}

int model_step(Instance *m, double h) {
    /* A communication step of several samples sees its inputs held over all of them. */
    long n = inst_samples_per_step(m, h, m->d.Ts);
    if (n < 0) return ST_ERROR;
    for (long j = 0; j < n; j++) controller(&m->d, 1);
    return ST_OK;
}
