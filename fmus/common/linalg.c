#include <math.h>
#include <string.h>

#include "linalg.h"

static void matmul(int n, const double *X, const double *Y, double *Z) {
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double s = 0.0;
            for (int k = 0; k < n; k++) s += X[i * n + k] * Y[k * n + j];
            Z[i * n + j] = s;
        }
}

int expm(int n, const double *M, double *E) {
    double S[LINALG_MAX * LINALG_MAX], term[LINALG_MAX * LINALG_MAX], tmp[LINALG_MAX * LINALG_MAX];
    if (n < 1 || n > LINALG_MAX) return -1;
    /* Scale so that ||M / 2^s||_1 <= 1/2; 30 Taylor terms then leave a remainder far below rounding. */
    double norm = 0.0;
    for (int j = 0; j < n; j++) {
        double col = 0.0;
        for (int i = 0; i < n; i++) col += fabs(M[i * n + j]);
        norm = fmax(norm, col);
    }
    int s = 0;
    if (norm > 0.5) s = (int)ceil(log2(norm / 0.5));
    double scale = ldexp(1.0, -s);
    for (int i = 0; i < n * n; i++) S[i] = M[i] * scale;
    memset(E, 0, sizeof(double) * n * n);
    memset(term, 0, sizeof(double) * n * n);
    for (int i = 0; i < n; i++) E[i * n + i] = term[i * n + i] = 1.0;
    for (int k = 1; k <= 30; k++) {
        matmul(n, term, S, tmp);
        for (int i = 0; i < n * n; i++) {
            term[i] = tmp[i] / k;
            E[i] += term[i];
        }
    }
    for (int k = 0; k < s; k++) {
        matmul(n, E, E, tmp);
        memcpy(E, tmp, sizeof(double) * n * n);
    }
    return 0;
}

int zoh_discretize(int n, int m, const double *A, const double *B, double h, double *Ad, double *Bd) {
    double Mx[LINALG_MAX * LINALG_MAX], E[LINALG_MAX * LINALG_MAX];
    int N = n + m;
    if (n < 1 || m < 0 || N > LINALG_MAX) return -1;
    memset(Mx, 0, sizeof(double) * N * N);
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) Mx[i * N + j] = A[i * n + j] * h;
        for (int j = 0; j < m; j++) Mx[i * N + n + j] = B[i * m + j] * h;
    }
    if (expm(N, Mx, E)) return -1;
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) Ad[i * n + j] = E[i * N + j];
        for (int j = 0; j < m; j++) Bd[i * m + j] = E[i * N + n + j];
    }
    return 0;
}
