/* int_gain keeps nothing between steps. */
#ifndef INT_GAIN_STATE_H
#define INT_GAIN_STATE_H
typedef struct {
    int unused;
} ModelState;
#endif
