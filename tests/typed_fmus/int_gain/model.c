/* int_gain: a Real output from Integer, Boolean and Real inputs, for typed connections. */
#include "cosim_fmu.h"

int model_initialize(Instance *m) {
    (void)m;
    return ST_OK;
}

void model_outputs(Instance *m) {
    m->d.y = m->d.g * m->d.x + (m->d.on ? (double)m->d.n : 0.0) + m->d.u;
    m->d.twice = 2 * m->d.n;
}

int model_step(Instance *m, double h) {
    (void)m;
    (void)h;
    return ST_OK;
}
