/* What robot_joints_controller keeps between samples besides its variables. */
#ifndef ROBOT_JOINTS_CONTROLLER_STATE_H
#define ROBOT_JOINTS_CONTROLLER_STATE_H
typedef struct {
    double q_prev[3];   /* measured angles of the previous sample (velocity estimate) */
    double integral[3]; /* velocity-loop integrators, arm-side torque (N m) */
} ModelState;
#endif
