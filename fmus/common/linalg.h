/* Small dense linear algebra for the plants' exact discretizations (row-major, n <= LINALG_MAX). */
#ifndef COSIM_LINALG_H
#define COSIM_LINALG_H

#define LINALG_MAX 24

/* Zero-order-hold discretization of dx/dt = A x + B u over h:
 * Ad = e^{A h}, Bd = (integral_0^h e^{A s} ds) B, from the exponential of [[A, B], [0, 0]] h.
 * A is n x n, B is n x m, n + m <= LINALG_MAX.  Returns 0, or -1 when the sizes are out of range. */
int zoh_discretize(int n, int m, const double *A, const double *B, double h, double *Ad, double *Bd);

/* e^{M} of an n x n matrix by scaling and squaring of a Taylor series (accurate to rounding). */
int expm(int n, const double *M, double *E);

#endif
