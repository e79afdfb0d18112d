/* What gantry keeps between steps besides its variables: per axis a cascade realization of its
 * transfer function, its zero-order-hold discretization and its state. */
#ifndef GANTRY_STATE_H
#define GANTRY_STATE_H
#define GANTRY_AXES 3
#define GANTRY_MAX_ENTRIES 5                       /* zero / pole entries per axis (a pair is one) */
#define GANTRY_MAX_ORDER (2 * GANTRY_MAX_ENTRIES)  /* states per axis */
typedef struct {
    int n;                                                /* order (states) of the axis */
    double A[GANTRY_MAX_ORDER * GANTRY_MAX_ORDER];        /* dx/dt = A x + B u, position = C x */
    double B[GANTRY_MAX_ORDER], C[GANTRY_MAX_ORDER];
    double Cv[GANTRY_MAX_ORDER], d;                       /* velocity dp/dt = Cv x + d u (Cv = C A, d = C B) */
    double Ad[GANTRY_MAX_ORDER * GANTRY_MAX_ORDER];       /* zero-order hold of (A, B) over h_discretized */
    double Bd[GANTRY_MAX_ORDER];
    double h_discretized;                                 /* 0: not discretized yet */
    double rho;                                           /* with friction: bound of the Jacobian's spectral radius */
    double x[GANTRY_MAX_ORDER];
} GantryAxis;
typedef struct {
    GantryAxis axis[GANTRY_AXES];
} ModelState;
#endif
