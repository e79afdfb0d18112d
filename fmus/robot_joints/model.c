/* robot_joints: rigid three-axis arm (base, shoulder, elbow) with geared motors and friction,
 * under a per-axis P position / PI velocity cascade sampled every Ts.  See README.md.  The physics
 * and the controller are fmus/common/robot_joints_physics.h, shared with the split plants
 * robot_joints_controller and robot_joints_mechanics. */
#include <string.h>

#include "cosim_fmu.h"
#include "robot_joints_physics.h"

static RobotArm arm_of(const ModelData *p) {
    RobotArm a;
    ROBOT_ARM_OF(p, a);
    return a;
}

static RobotServo servo_of(const ModelData *p) {
    RobotServo c;
    ROBOT_SERVO_OF(p, c);
    return c;
}

int model_initialize(Instance *m) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    RobotArm arm = arm_of(p);
    /* The arm starts at rest at the first reference, its integrators holding it against gravity. */
    double hold[3];
    for (int i = 0; i < 3; i++) {
        s->x[i] = p->q_ref[i];
        s->x[3 + i] = 0.0;
        s->q_prev[i] = p->q_ref[i];
    }
    robot_gravity(&arm, s->x, hold);
    for (int i = 0; i < 3; i++) s->integral[i] = p->gravity_compensation ? 0.0 : hold[i];
    return ST_OK;
}

/* Controller output (motor torques) for the current sample; `commit` advances its memory. */
static void controller(ModelData *p, const RobotArm *arm, int commit, double *tau_m) {
    RobotServo servo = servo_of(p);
    robot_controller(&servo, arm, p->q_ref, p->s.x, p->s.q_prev, p->s.integral, commit, tau_m);
}

void model_outputs(Instance *m) {
    ModelData *p = &m->d;
    RobotArm arm = arm_of(p);
    double tcp[3];
    robot_tcp(&arm, p->s.x, tcp);
    for (int i = 0; i < 3; i++) p->q[i] = p->s.x[i];
    p->tcp_x = tcp[0];
    p->tcp_y = tcp[1];
    p->tcp_z = tcp[2];
    controller(p, &arm, 0, p->torque);
}

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    RobotArm arm = arm_of(p);
    long count = inst_samples_per_step(m, h, p->Ts);
    if (count < 0) return ST_ERROR;
    /* The controller samples the state at each Ts and holds its torques while the arm integrates. */
    for (long j = 0; j < count; j++) {
        double tau[3];
        controller(p, &arm, 1, tau);
        if (robot_advance(&arm, p->s.x, tau, p->Ts, p->substeps)) {
            inst_log(m, ST_ERROR, "logStatusError", "singular mass matrix at t = %.6g s", m->time);
            return ST_ERROR;
        }
    }
    return ST_OK;
}
