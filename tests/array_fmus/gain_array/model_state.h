/* What gain_array keeps between steps: one state per channel. */
#ifndef GAIN_ARRAY_STATE_H
#define GAIN_ARRAY_STATE_H
typedef struct {
    double x[4];
} ModelState;
#endif
