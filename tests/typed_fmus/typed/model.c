/* typed: Integer and Boolean outputs that change at every step (count, odd) and a Real output
 * computed from Integer, Boolean and Real inputs (y), for connections of every scalar type. */
#include "cosim_fmu.h"

int model_initialize(Instance *m) {
    m->d.s.k = 0;
    return ST_OK;
}

void model_outputs(Instance *m) {
    ModelData *p = &m->d;
    p->count = p->start + p->stride * p->s.k;
    p->odd = (p->count % 2) != 0;
    p->level = 100.0 * p->count;
    p->y = p->g * p->x + (p->on ? (double)p->n : 0.0) + p->u;
    p->twice = 2 * p->n;
}

int model_step(Instance *m, double h) {
    (void)h;
    m->d.s.k += 1;
    return ST_OK;
}
