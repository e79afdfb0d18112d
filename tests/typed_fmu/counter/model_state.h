/* What counter keeps between steps: the lag's state and the step count. */
#ifndef COUNTER_STATE_H
#define COUNTER_STATE_H
typedef struct {
    double x;
    int steps;
} ModelState;
#endif
