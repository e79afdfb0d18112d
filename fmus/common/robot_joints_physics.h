/* The one definition of the robot_joints arm (fmus/robot_joints/README.md): its rigid-body dynamics
 * with geared motors and friction, integrated by RK4 with the motor torques held over a sample, and
 * its per-axis P position / PI velocity cascade.  Shared by the monolithic plant (fmus/robot_joints)
 * and its two halves (fmus/robot_joints_controller, fmus/robot_joints_mechanics).  Each plant keeps
 * its own variables and state and hands these functions plain numbers (RobotArm, RobotServo), so the
 * same operations in the same order make the split plants reproduce the monolithic one bit for bit
 * when they are connected at the controller's samples.
 *
 * State x = (q1, q2, q3, dq1/dt, dq2/dt, dq3/dt): joint angles and rates, arm side. */
#ifndef ROBOT_JOINTS_PHYSICS_H
#define ROBOT_JOINTS_PHYSICS_H

#include <math.h>
#include <string.h>

/* The arm and its drive trains, named as in the plants' variable tables. */
typedef struct {
    double d1, a1, a2, a3;           /* geometry (m) */
    double J1, m2, m3, c3, g;        /* links and gravity */
    double n[3], J_m[3], f_v[3], f_c[3], w_c[3];   /* drive train per axis, motor side */
    int coulomb;
} RobotArm;

/* The cascade controller's gains per axis (arm side), its sample time and gear ratios. */
typedef struct {
    double Kp[3], Kv[3], Ki[3], n[3];
    double Ts;
    int gravity_compensation;
} RobotServo;

/* A RobotArm / RobotServo from a plant's parameters: each plant's ModelData is generated from its own
 * variable table, so these take any struct with the fields named as above. */
#define ROBOT_ARM_OF(p, a) do {                                                                    \
        RobotArm robot_arm_ = {(p)->d1, (p)->a1, (p)->a2, (p)->a3, (p)->J1, (p)->m2, (p)->m3, (p)->c3, \
                               (p)->g, {0}, {0}, {0}, {0}, {0}, (p)->coulomb};                       \
        memcpy(robot_arm_.n, (p)->n, sizeof robot_arm_.n);                                          \
        memcpy(robot_arm_.J_m, (p)->J_m, sizeof robot_arm_.J_m);                                    \
        memcpy(robot_arm_.f_v, (p)->f_v, sizeof robot_arm_.f_v);                                    \
        memcpy(robot_arm_.f_c, (p)->f_c, sizeof robot_arm_.f_c);                                    \
        memcpy(robot_arm_.w_c, (p)->w_c, sizeof robot_arm_.w_c);                                    \
        (a) = robot_arm_;                                                                           \
    } while (0)

#define ROBOT_SERVO_OF(p, c) do {                                                                  \
        RobotServo robot_servo_ = {{0}, {0}, {0}, {0}, (p)->Ts, (p)->gravity_compensation};         \
        memcpy(robot_servo_.Kp, (p)->Kp, sizeof robot_servo_.Kp);                                   \
        memcpy(robot_servo_.Kv, (p)->Kv, sizeof robot_servo_.Kv);                                   \
        memcpy(robot_servo_.Ki, (p)->Ki, sizeof robot_servo_.Ki);                                   \
        memcpy(robot_servo_.n, (p)->n, sizeof robot_servo_.n);                                      \
        (c) = robot_servo_;                                                                         \
    } while (0)

typedef struct { double v[3]; } V3;

static inline V3 v3(double x, double y, double z) { V3 r = {{x, y, z}}; return r; }
static inline V3 add(V3 a, V3 b) { return v3(a.v[0] + b.v[0], a.v[1] + b.v[1], a.v[2] + b.v[2]); }
static inline V3 sub(V3 a, V3 b) { return v3(a.v[0] - b.v[0], a.v[1] - b.v[1], a.v[2] - b.v[2]); }
static inline V3 scale(V3 a, double s) { return v3(a.v[0] * s, a.v[1] * s, a.v[2] * s); }
static inline double dot(V3 a, V3 b) { return a.v[0] * b.v[0] + a.v[1] * b.v[1] + a.v[2] * b.v[2]; }
static inline V3 cross(V3 a, V3 b) {
    return v3(a.v[1] * b.v[2] - a.v[2] * b.v[1], a.v[2] * b.v[0] - a.v[0] * b.v[2], a.v[0] * b.v[1] - a.v[1] * b.v[0]);
}

/* The arm's geometry at q: joint axes k, joint points o, centres of mass c, link inertia
 * tensors in the world frame I (row-major 3x3), and the tool centre point. */
typedef struct {
    V3 k[3], o[3], c[3], tcp;
    double I[3][9];
    double m[3];
} Geometry;

/* Inertia R diag(d) R^T of a link whose local axes are (e_rho, e_t, e_z) rotated by beta about e_t. */
static inline void world_inertia(double *I, V3 ex, V3 ey, V3 ez, const double d[3]) {
    V3 axes[3] = {ex, ey, ez};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double s = 0.0;
            for (int a = 0; a < 3; a++) s += axes[a].v[i] * d[a] * axes[a].v[j];
            I[i * 3 + j] = s;
        }
}

static inline void robot_geometry(const RobotArm *p, const double *q, Geometry *G) {
    double c1 = cos(q[0]), s1 = sin(q[0]);
    double c2 = cos(q[1]), s2 = sin(q[1]);
    double c23 = cos(q[1] + q[2]), s23 = sin(q[1] + q[2]);
    V3 ez = v3(0, 0, 1), er = v3(c1, s1, 0), et = v3(-s1, c1, 0);
    V3 upper = add(scale(er, s2), scale(ez, c2));     /* local z of link 2 */
    V3 upper_x = sub(scale(er, c2), scale(ez, s2));   /* local x of link 2 */
    V3 fore = sub(scale(er, c23), scale(ez, s23));    /* local x of link 3 */
    V3 fore_z = add(scale(er, s23), scale(ez, c23));  /* local z of link 3 */
    G->k[0] = ez;
    G->k[1] = et;
    G->k[2] = et;
    G->o[0] = v3(0, 0, 0);
    G->o[1] = add(scale(er, p->a1), scale(ez, p->d1));
    G->o[2] = add(G->o[1], scale(upper, p->a2));
    G->tcp = add(G->o[2], scale(fore, p->a3));
    G->c[0] = v3(0, 0, 0.5 * p->d1);
    G->c[1] = add(G->o[1], scale(upper, 0.5 * p->a2));
    G->c[2] = add(G->o[2], scale(fore, p->c3));
    G->m[0] = 0.0; /* the base's mass never moves vertically or sideways: only J1 matters */
    G->m[1] = p->m2;
    G->m[2] = p->m3;
    double d1[3] = {0.0, 0.0, p->J1};
    double rod2 = p->m2 * p->a2 * p->a2 / 12.0, rod3 = p->m3 * p->a3 * p->a3 / 12.0;
    double d2[3] = {rod2, rod2, 0.0};   /* rod along its local z */
    double d3[3] = {0.0, rod3, rod3};   /* rod along its local x */
    world_inertia(G->I[0], er, et, ez, d1);
    world_inertia(G->I[1], upper_x, et, upper, d2);
    world_inertia(G->I[2], fore, et, fore_z, d3);
}

static inline V3 mat_vec(const double *I, V3 w) {
    return v3(I[0] * w.v[0] + I[1] * w.v[1] + I[2] * w.v[2], I[3] * w.v[0] + I[4] * w.v[1] + I[5] * w.v[2],
              I[6] * w.v[0] + I[7] * w.v[1] + I[8] * w.v[2]);
}

/* Recursive Newton-Euler in the world frame: the joint torques (arm side, links only) that give
 * accelerations qdd at (q, qd) under gravity g. */
static inline void rnea(const Geometry *G, const double *qd, const double *qdd, double g, double *tau) {
    V3 w[3], alpha[3], a_o[3], a_c[3];
    V3 w_prev = v3(0, 0, 0), alpha_prev = v3(0, 0, 0), a_prev = v3(0, 0, g), o_prev = G->o[0];
    for (int i = 0; i < 3; i++) {
        V3 r = sub(G->o[i], o_prev);
        a_o[i] = add(a_prev, add(cross(alpha_prev, r), cross(w_prev, cross(w_prev, r))));
        w[i] = add(w_prev, scale(G->k[i], qd[i]));
        alpha[i] = add(alpha_prev, add(scale(G->k[i], qdd[i]), cross(w_prev, scale(G->k[i], qd[i]))));
        V3 rc = sub(G->c[i], G->o[i]);
        a_c[i] = add(a_o[i], add(cross(alpha[i], rc), cross(w[i], cross(w[i], rc))));
        w_prev = w[i];
        alpha_prev = alpha[i];
        a_prev = a_o[i];
        o_prev = G->o[i];
    }
    V3 f_next = v3(0, 0, 0), n_next = v3(0, 0, 0);
    for (int i = 2; i >= 0; i--) {
        V3 f = add(scale(a_c[i], G->m[i]), f_next);
        V3 lever_next = i < 2 ? sub(G->o[i + 1], G->o[i]) : v3(0, 0, 0);
        V3 n = add(add(mat_vec(G->I[i], alpha[i]), cross(w[i], mat_vec(G->I[i], w[i]))),
                   add(cross(sub(G->c[i], G->o[i]), scale(a_c[i], G->m[i])),
                       add(n_next, cross(lever_next, f_next))));
        tau[i] = dot(G->k[i], n);
        f_next = f;
        n_next = n;
    }
}

/* Solve the 3x3 system A x = b by Gaussian elimination with partial pivoting. */
static inline int solve3(double A[3][3], double *b, double *x) {
    for (int c = 0; c < 3; c++) {
        int piv = c;
        for (int r = c + 1; r < 3; r++)
            if (fabs(A[r][c]) > fabs(A[piv][c])) piv = r;
        if (fabs(A[piv][c]) < 1e-300) return -1;
        if (piv != c) {
            for (int j = 0; j < 3; j++) {
                double t = A[c][j];
                A[c][j] = A[piv][j];
                A[piv][j] = t;
            }
            double t = b[c];
            b[c] = b[piv];
            b[piv] = t;
        }
        for (int r = c + 1; r < 3; r++) {
            double f = A[r][c] / A[c][c];
            for (int j = c; j < 3; j++) A[r][j] -= f * A[c][j];
            b[r] -= f * b[c];
        }
    }
    for (int r = 2; r >= 0; r--) {
        double s = b[r];
        for (int j = r + 1; j < 3; j++) s -= A[r][j] * x[j];
        x[r] = s / A[r][r];
    }
    return 0;
}

/* Arm-side friction torque of axis i at joint rate qd (motor side f_v, f_c through the gear). */
static inline double friction(const RobotArm *p, int i, double qd) {
    double w = p->n[i] * qd;
    double motor = p->f_v[i] * w + (p->coulomb ? p->f_c[i] * tanh(w / p->w_c[i]) : 0.0);
    return p->n[i] * motor;
}

/* dx/dt of the arm driven by the motor torques tau_m (motor side). */
static inline int robot_derivative(const RobotArm *p, const double *x, const double *tau_m, double *dx) {
    Geometry G;
    double zero[3] = {0, 0, 0}, bias[3], M[3][3], rhs[3], qdd[3];
    robot_geometry(p, x, &G);
    rnea(&G, x + 3, zero, p->g, bias);
    for (int j = 0; j < 3; j++) {
        double e[3] = {0, 0, 0}, col[3];
        e[j] = 1.0;
        rnea(&G, zero, e, 0.0, col);
        for (int i = 0; i < 3; i++) M[i][j] = col[i];
    }
    for (int i = 0; i < 3; i++) {
        M[i][i] += p->n[i] * p->n[i] * p->J_m[i];
        rhs[i] = p->n[i] * tau_m[i] - bias[i] - friction(p, i, x[3 + i]);
    }
    if (solve3(M, rhs, qdd)) return -1;
    for (int i = 0; i < 3; i++) {
        dx[i] = x[3 + i];
        dx[3 + i] = qdd[i];
    }
    return 0;
}

/* Gravity torques at rest (arm side), to start the velocity integrators in equilibrium. */
static inline void robot_gravity(const RobotArm *p, const double *q, double *tau) {
    Geometry G;
    double zero[3] = {0, 0, 0};
    robot_geometry(p, q, &G);
    rnea(&G, zero, zero, p->g, tau);
}

/* One controller sample Ts of the mechanics: `substeps` classic RK4 steps of dt = Ts / substeps with
 * the motor torques tau_m held.  Returns 0, or -1 where the mass matrix is singular. */
static inline int robot_advance(const RobotArm *p, double *x, const double *tau_m, double Ts, int substeps) {
    double dt = Ts / substeps;
    for (int k = 0; k < substeps; k++) {
        double k1[6], k2[6], k3[6], k4[6], xt[6];
        int bad = robot_derivative(p, x, tau_m, k1);
        for (int i = 0; i < 6; i++) xt[i] = x[i] + 0.5 * dt * k1[i];
        bad |= robot_derivative(p, xt, tau_m, k2);
        for (int i = 0; i < 6; i++) xt[i] = x[i] + 0.5 * dt * k2[i];
        bad |= robot_derivative(p, xt, tau_m, k3);
        for (int i = 0; i < 6; i++) xt[i] = x[i] + dt * k3[i];
        bad |= robot_derivative(p, xt, tau_m, k4);
        if (bad) return -1;
        for (int i = 0; i < 6; i++) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    return 0;
}

/* The tool centre point at joint angles q (forward kinematics). */
static inline void robot_tcp(const RobotArm *p, const double *q, double tcp[3]) {
    Geometry G;
    robot_geometry(p, q, &G);
    for (int i = 0; i < 3; i++) tcp[i] = G.tcp.v[i];
}

/* The cascade, per axis (the arm model `arm` gives the gravity torque at the measured angles):
 *     v_ref = Kp (q_ref - q),  e_v = v_ref - (q - q_prev) / Ts,  I += Ki Ts e_v,
 *     tau_m = (Kv e_v + I + G(q)) / n.
 * Writes the motor torques of the current sample for the references q_ref and the measured angles q;
 * `commit` advances the memory (q_prev, integral) to this sample. */
static inline void robot_controller(const RobotServo *c, const RobotArm *arm, const double *q_ref, const double *q,
                                    double *q_prev, double *integral, int commit, double *tau_m) {
    double hold[3] = {0.0, 0.0, 0.0};
    if (c->gravity_compensation) robot_gravity(arm, q, hold);
    for (int i = 0; i < 3; i++) {
        double q_meas = q[i];
        double v_meas = (q_meas - q_prev[i]) / c->Ts;
        double e_v = c->Kp[i] * (q_ref[i] - q_meas) - v_meas;
        double next = integral[i] + c->Ki[i] * c->Ts * e_v;
        tau_m[i] = (c->Kv[i] * e_v + next + hold[i]) / c->n[i];
        if (commit) {
            integral[i] = next;
            q_prev[i] = q_meas;
        }
    }
}

#endif
