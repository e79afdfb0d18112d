/* What robot_joints keeps between samples besides its variables. */
#ifndef ROBOT_JOINTS_STATE_H
#define ROBOT_JOINTS_STATE_H
typedef struct {
    double x[6];        /* joint angles q1..q3 (rad) and rates (rad/s), arm side */
    double q_prev[3];   /* measured angles of the previous sample (velocity estimate) */
    double integral[3]; /* velocity-loop integrators, arm-side torque (N m) */
} ModelState;
#endif
