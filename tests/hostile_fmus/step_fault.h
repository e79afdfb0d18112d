/* What the doStep-fault plants share (README.md): the first-order plant y[n+1] = a y[n] + b u[n],
 * a trial counter that outlives reset, and the call of the plant's own fault() at doStep fault_step
 * of trial fault_trial.  Each plant's model.c includes this and defines fault(), which logs what it
 * is about to do and then strikes; it returns the status doStep gives when it comes back at all. */
#ifndef HOSTILE_STEP_FAULT_H
#define HOSTILE_STEP_FAULT_H

#include "cosim_fmu.h"

/* Trials this library has started in this process: reset clears an instance, this survives it. */
static long trials_seen = 0;

static int fault(Instance *m);

/* The log line every fault starts with: what it does, where in the trial. */
#define FAULT_LOG(m, what) \
    inst_log((m), ST_WARNING, "logStatusWarning", "injected fault: %s at doStep %ld of trial %ld (from t = %g s)", \
             (what), (m)->d.s.steps, (m)->d.s.trial, (m)->time)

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
        int status = fault(m);
        if (status != ST_OK) return status;
    }
    s->x = p->a * s->x + p->b * p->u;
    s->steps++;
    return ST_OK;
}

#endif
