/* init_hang: a first-order plant whose exitInitializationMode sleeps forever in trial fault_trial */
#define _GNU_SOURCE
#include <math.h>
#include <signal.h>
#include <stdint.h>
#include <stdlib.h>
#include <unistd.h>

#include "cosim_fmu.h"

/* Trials this library has started in this process: reset clears an instance, this survives it. */
static long trials_seen = 0;

int model_initialize(Instance *m) {
    m->d.s.x = 0.0;
    m->d.s.steps = 0;
    m->d.s.trial = -1;
    if (trials_seen == m->d.fault_trial) {   /* trials_seen trials have stepped: this one is trial fault_trial */
        inst_log(m, ST_WARNING, "logStatusWarning", "injected fault: pause() forever in exitInitializationMode of trial %ld", trials_seen);
        for (;;) pause();
    }
    return ST_OK;
}

void model_outputs(Instance *m) { m->d.y = m->d.s.x; }

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    (void)h;
    if (s->steps == 0) s->trial = trials_seen++;   /* the first doStep after an initialization */
    s->x = p->a * s->x + p->b * p->u;
    s->steps++;
    return ST_OK;
}
