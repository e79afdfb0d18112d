/* What typed keeps between steps: the number of steps taken. */
#ifndef TYPED_STATE_H
#define TYPED_STATE_H
typedef struct {
    int k;
} ModelState;
#endif
