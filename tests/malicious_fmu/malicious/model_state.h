/* What malicious keeps between steps: the state of y[n+1] = a y[n] + b u[n] and the fault bookkeeping. */
#ifndef HOSTILE_STATE_H
#define HOSTILE_STATE_H
typedef struct {
    double x;
    long steps;   /* doSteps taken in this trial */
    long trial;   /* which trial of this process this is (-1 before the first doStep) */
} ModelState;
#endif
