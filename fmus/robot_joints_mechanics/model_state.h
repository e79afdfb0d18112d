/* What robot_joints_mechanics keeps between samples besides its variables. */
#ifndef ROBOT_JOINTS_MECHANICS_STATE_H
#define ROBOT_JOINTS_MECHANICS_STATE_H
typedef struct {
    double x[6];        /* joint angles q1..q3 (rad) and rates (rad/s), arm side */
} ModelState;
#endif
