/* counter: x <- a x + (1 - a) u, y = x; count = doSteps since initialization. */
#include "cosim_fmu.h"

int model_initialize(Instance *m) {
    m->d.s.x = 0.0;
    m->d.s.steps = 0;
    return ST_OK;
}

void model_outputs(Instance *m) {
    m->d.y = m->d.s.x;
    m->d.count = m->d.s.steps;
}

int model_step(Instance *m, double h) {
    (void)h;
    m->d.s.x = m->d.a * m->d.s.x + (1.0 - m->d.a) * m->d.u;
    m->d.s.steps++;
    return ST_OK;
}
