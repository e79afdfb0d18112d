/* What counter keeps between steps: the number of steps taken. */
#ifndef COUNTER_STATE_H
#define COUNTER_STATE_H
typedef struct {
    int k;
} ModelState;
#endif
