/* error_step: a first-order plant whose doStep fails at step fail_step of trial fail_trial. */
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

void model_outputs(Instance *m) { m->d.y = m->d.s.x; }

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    (void)h;
    count_trial(s);
    if (s->trial == p->fail_trial && s->steps == p->fail_step) {
        inst_log(m, p->fail_status, "logStatusError",
                 "injected fault: doStep %ld of trial %ld (from t = %g s) fails with status %d", s->steps, s->trial,
                 m->time, p->fail_status);
        return p->fail_status;
    }
    s->x = p->a * s->x + p->b * p->u;
    s->steps++;
    return ST_OK;
}
