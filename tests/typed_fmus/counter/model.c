/* counter: an Integer and a Boolean output that change at every step, for typed connections. */
#include "cosim_fmu.h"

int model_initialize(Instance *m) {
    m->d.s.k = 0;
    return ST_OK;
}

void model_outputs(Instance *m) {
    m->d.count = m->d.start + m->d.stride * m->d.s.k;
    m->d.odd = (m->d.count % 2) != 0;
    m->d.level = 100.0 * m->d.count;
}

int model_step(Instance *m, double h) {
    (void)h;
    m->d.s.k += 1;
    return ST_OK;
}
