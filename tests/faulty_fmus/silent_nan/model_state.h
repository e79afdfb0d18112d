/* What silent_nan keeps between steps: the state of y[n+1] = a y[n] + b u[n] and the fault bookkeeping. */
#ifndef FAULTY_STATE_H
#define FAULTY_STATE_H
typedef struct {
    double x;
    long steps;   /* doSteps taken in this trial */
    long trial;   /* which trial of this process this is (-1 before the first doStep) */
} ModelState;
#endif
/* tests/faulty.py patches its copy of common/instance.c to skip the finite-output check when this
 * is defined: this plant behaves like a foreign FMU that never looks at its outputs. */
#define FAULTY_UNCHECKED_OUTPUTS 1
