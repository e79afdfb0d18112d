/* What two_mass_mechanics keeps between samples besides its variables. */
#ifndef TWO_MASS_MECHANICS_STATE_H
#define TWO_MASS_MECHANICS_STATE_H
typedef struct {
    double x[4];          /* y, dy/dt, z, dz/dt */
    double Ad[16], Bd[4]; /* zero-order-hold discretization over one integration step Ts */
    double A[16];         /* continuous-time system matrix, kept for the arm acceleration */
} ModelState;
#endif
