/* The one definition of the two-mass flexible joint (Wallen, Norrlof & Gunnarsson 2009, eqs. 34) and
 * of its motor-angle controller F, shared by the monolithic plant (fmus/two_mass) and its two halves
 * (fmus/two_mass_controller, fmus/two_mass_mechanics).  Every function works on plain numbers, so each
 * plant keeps its own variables and state; the same operations in the same order make the split
 * plants reproduce the monolithic one bit for bit when they are connected at the controller's samples.
 *
 * State x = (y, dy/dt, z, dz/dt): motor angle and speed, arm angle and speed (arm side). */
#ifndef TWO_MASS_PHYSICS_H
#define TWO_MASS_PHYSICS_H

#include <string.h>

#include "linalg.h"

/* Continuous-time dx/dt = A x + B u of eqs. (34), u the controller output (torque k_u u on the motor). */
static inline void two_mass_system(double J_m, double J_a, double k, double d, double f_m, double k_u, double r_g,
                                   double A[16], double B[4]) {
    double a[16] = {
        0.0, 1.0, 0.0, 0.0,
        -r_g * r_g * k / J_m, -(f_m + r_g * r_g * d) / J_m, r_g * k / J_m, r_g * d / J_m,
        0.0, 0.0, 0.0, 1.0,
        r_g * k / J_a, r_g * d / J_a, -k / J_a, -d / J_a,
    };
    double b[4] = {0.0, k_u / J_m, 0.0, 0.0};
    memcpy(A, a, sizeof a);
    memcpy(B, b, sizeof b);
}

/* The physics is linear: with u held over one sample Ts, one exact zero-order-hold step
 * x <- Ad x + Bd u (matrix exponential of [[A, B], [0, 0]] Ts).  Returns 0, or -1 on failure. */
static inline int two_mass_discretize(const double A[16], const double B[4], double Ts, double Ad[16], double Bd[4]) {
    return zoh_discretize(4, 1, A, B, Ts, Ad, Bd);
}

/* One sample of the mechanics: x <- Ad x + Bd u. */
static inline void two_mass_advance(const double Ad[16], const double Bd[4], double x[4], double u) {
    double next[4];
    for (int i = 0; i < 4; i++) {
        next[i] = Bd[i] * u;
        for (int k = 0; k < 4; k++) next[i] += Ad[i * 4 + k] * x[k];
    }
    memcpy(x, next, sizeof next);
}

/* The arm's angular acceleration d2z/dt2 (row 4 of A x; the torque acts on the motor only). */
static inline double two_mass_arm_acceleration(const double A[16], const double x[4]) {
    return A[12] * x[0] + A[13] * x[1] + A[14] * x[2] + A[15] * x[3];
}

/* Controller F: discrete PD on the control error e = r - y with a filtered derivative (backward Euler),
 *     D[n] = a D[n-1] + K_d/(T_f + Ts) (e[n] - e[n-1]),  a = T_f/(T_f + Ts),   u[n] = K_p e[n] + D[n].
 * Returns u[n] for the error e of the current sample; `commit` advances the memory (*e_prev, *D) to it. */
static inline double two_mass_controller(double K_p, double K_d, double T_f, double Ts, double e, double *e_prev,
                                         double *D, int commit) {
    double a = T_f / (T_f + Ts);
    double Dn = a * *D + K_d / (T_f + Ts) * (e - *e_prev);
    if (commit) {
        *D = Dn;
        *e_prev = e;
    }
    return K_p * e + Dn;
}

#endif
