/* self_stop: a first-order plant whose doStep stops its own process (SIGSTOP) at step fault_step of trial fault_trial */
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
    return ST_OK;
}

void model_outputs(Instance *m) { m->d.y = m->d.s.x; }

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    (void)h;
    if (s->steps == 0) s->trial = trials_seen++;   /* the first doStep after an initialization */
    if (s->trial == p->fault_trial && s->steps == p->fault_step) {
        inst_log(m, ST_WARNING, "logStatusWarning", "injected fault: raise(SIGSTOP) at doStep %ld of trial %ld (from t = %g s)",
                 s->steps, s->trial, m->time);
        raise(SIGSTOP);   /* nobody sends SIGCONT: the process stays stopped */
    }
    s->x = p->a * s->x + p->b * p->u;
    s->steps++;
    return ST_OK;
}
