/* silent_nan: a first-order plant whose output is NaN from nan_time on in trial nan_trial. */
#include <math.h>
#include <stdlib.h>

#include "cosim_fmu.h"

/* Trials this library has started in this process: reset clears an instance, this survives it. */
static long trials_seen = 0;

int model_initialize(Instance *m) {
    m->d.s.x = 0.0;
    m->d.s.steps = 0;
    m->d.s.trial = -1;
    return ST_OK;
}

/* The first doStep after an initialization starts a new trial. */
static void count_trial(ModelState *s) {
    if (s->steps == 0) s->trial = trials_seen++;
}

void model_outputs(Instance *m) {
    ModelData *p = &m->d;
    int faulty = p->s.trial == p->nan_trial && m->time >= p->nan_time * (1.0 - 1e-12);
    p->y = faulty ? NAN : p->s.x;
}

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    (void)h;
    count_trial(s);
    s->x = p->a * s->x + p->b * p->u;
    s->steps++;
    return ST_OK;
}
