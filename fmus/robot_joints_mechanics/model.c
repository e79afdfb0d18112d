/* robot_joints_mechanics: the arm of robot_joints (fmus/common/robot_joints_physics.h) without its
 * controller.  The motor torques are held over each sample Ts and integrated by the same RK4 substeps
 * as in robot_joints; the outputs follow from the state alone. */
#include <string.h>

#include "cosim_fmu.h"
#include "robot_joints_physics.h"

static RobotArm arm_of(const ModelData *p) {
    RobotArm a;
    ROBOT_ARM_OF(p, a);
    return a;
}

int model_initialize(Instance *m) {
    ModelData *p = &m->d;
    for (int i = 0; i < 3; i++) {   /* at rest at q0 */
        p->s.x[i] = p->q0[i];
        p->s.x[3 + i] = 0.0;
    }
    return ST_OK;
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
}

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    RobotArm arm = arm_of(p);
    long count = inst_samples_per_step(m, h, p->Ts);
    if (count < 0) return ST_ERROR;
    for (long j = 0; j < count; j++)
        if (robot_advance(&arm, p->s.x, p->torque, p->Ts, p->substeps)) {
            inst_log(m, ST_ERROR, "logStatusError", "singular mass matrix at t = %.6g s", m->time);
            return ST_ERROR;
        }
    return ST_OK;
}
