/* robot_joints_controller: the per-axis P position / PI velocity cascade of robot_joints
 * (fmus/common/robot_joints_physics.h) as a component of its own.  Its output is the motor torques of
 * the current sample, computed from the inputs q_ref and q set at that sample (direct feedthrough); a
 * step commits that sample and holds the output until the next. */
#include <string.h>

#include "cosim_fmu.h"
#include "robot_joints_physics.h"

/* The controller's model of the arm, for its gravity torque: only the geometry and the masses enter
 * G(q) (inertias, motors and friction multiply zero rates and accelerations there, so they are left
 * at zero and G(q) is the monolithic plant's to the last bit). */
static RobotArm arm_model(const ModelData *p) {
    RobotArm a;
    memset(&a, 0, sizeof a);
    a.d1 = p->d1;
    a.a1 = p->a1;
    a.a2 = p->a2;
    a.m2 = p->m2;
    a.m3 = p->m3;
    a.c3 = p->c3;
    a.g = p->g;
    memcpy(a.n, p->n, sizeof a.n);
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
    /* The arm is at rest where it is measured at the start: the velocity estimate starts at zero and,
     * without gravity compensation, the integrators hold the arm there. */
    RobotArm arm = arm_model(p);
    double hold[3];
    robot_gravity(&arm, p->q, hold);
    for (int i = 0; i < 3; i++) {
        s->q_prev[i] = p->q[i];
        s->integral[i] = p->gravity_compensation ? 0.0 : hold[i];
    }
    return ST_OK;
}

static void controller(ModelData *p, int commit, double *tau_m) {
    RobotArm arm = arm_model(p);
    RobotServo servo = servo_of(p);
    robot_controller(&servo, &arm, p->q_ref, p->q, p->s.q_prev, p->s.integral, commit, tau_m);
}

void model_outputs(Instance *m) {
    controller(&m->d, 0, m->d.torque);
}

int model_step(Instance *m, double h) {
    /* A communication step of several samples sees its inputs held over all of them. */
    long count = inst_samples_per_step(m, h, m->d.Ts);
    if (count < 0) return ST_ERROR;
    for (long j = 0; j < count; j++) {
        double tau[3];
        controller(&m->d, 1, tau);
    }
    return ST_OK;
}
