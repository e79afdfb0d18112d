/* two_mass: the physics of eqs. (34) of Wallen et al. (2009) and the motor-angle PD controller F. */
#include <math.h>
#include <string.h>

#include "cosim_fmu.h"
#include "linalg.h"

int model_initialize(Instance *m) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    double rg = p->r_g;
    double A[16] = {
        0.0, 1.0, 0.0, 0.0,
        -rg * rg * p->k / p->J_m, -(p->f_m + rg * rg * p->d) / p->J_m, rg * p->k / p->J_m, rg * p->d / p->J_m,
        0.0, 0.0, 0.0, 1.0,
        rg * p->k / p->J_a, rg * p->d / p->J_a, -p->k / p->J_a, -p->d / p->J_a,
    };
    double B[4] = {0.0, p->k_u / p->J_m, 0.0, 0.0};
    memcpy(s->A, A, sizeof A);
    /* The physics is linear, so one exact zero-order-hold step per controller sample. */
    if (zoh_discretize(4, 1, A, B, p->Ts, s->Ad, s->Bd)) {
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
    double e = p->r - s->x[0];
    double a = p->T_f / (p->T_f + p->Ts);
    double D = a * s->D + p->K_d / (p->T_f + p->Ts) * (e - s->e_prev);
    if (commit) {
        s->D = D;
        s->e_prev = e;
    }
    return p->K_p * e + D;
}

void model_outputs(Instance *m) {
    ModelData *p = &m->d;
    const double *x = p->s.x, *A = p->s.A;
    p->motor_angle = x[0];
    p->arm_angle = x[2];
    p->arm_acceleration = A[12] * x[0] + A[13] * x[1] + A[14] * x[2] + A[15] * x[3];
    p->motor_torque = controller(p, 0);
}

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    long n = inst_samples_per_step(m, h, p->Ts);
    if (n < 0) return ST_ERROR;
    for (long j = 0; j < n; j++) {
        double u = controller(p, 1);
        double x[4];
        for (int i = 0; i < 4; i++) {
            x[i] = s->Bd[i] * u;
            for (int k = 0; k < 4; k++) x[i] += s->Ad[i * 4 + k] * s->x[k];
        }
        memcpy(s->x, x, sizeof x);
    }
    return ST_OK;
}
