/* open_hang: a first-order plant whose shared library never finishes loading (its constructor sleeps forever) */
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
    s->x = p->a * s->x + p->b * p->u;
    s->steps++;
    return ST_OK;
}

/* The dynamic loader runs this when the library is loaded: the FMU can never be opened. */
__attribute__((constructor)) static void never_loaded(void) {
    for (;;) pause();
}
