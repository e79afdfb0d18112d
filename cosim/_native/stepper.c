/* cosim's native inner loops, compiled on first use by cosim.native (no headers beyond libc).
 *
 * 1. Trial stepping: one call runs a whole trial over an FMU's own function pointers, exactly as
 *    FmuPlant._samples does from Python: set the inputs of sample n, (n == 0: exit initialization
 *    mode), get the outputs of sample n, and, before the next sample, doStep(t0 + n*h, h).
 *    The FMI function types are declared here with plain C types (FMI 2.0: fmi2Real = double,
 *    fmi2ValueReference = unsigned int, fmi2Boolean = int; FMI 3.0: fmi3Float64 = double,
 *    fmi3ValueReference = uint32_t, fmi3Boolean = bool).
 * 2. F-NOILC's Riccati pass and xi recursion (cosim.learners.norm_optimal), single input per channel.
 *
 * Status convention of the steppers: returns the first FMI status > 1 (warning is not a failure, as
 * in fmpy) or 0; *fail_sample and *fail_call say where (call: 0 set, 1 exitInit, 2 get, 3 doStep). */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef int (*fmi2SetRealT)(void *, const unsigned int *, size_t, const double *);
typedef int (*fmi2GetRealT)(void *, const unsigned int *, size_t, double *);
typedef int (*fmi2DoStepT)(void *, double, double, int);
typedef int (*fmiExitInitT)(void *);
typedef int (*fmi3SetFloat64T)(void *, const uint32_t *, size_t, const double *, size_t);
typedef int (*fmi3GetFloat64T)(void *, const uint32_t *, size_t, double *, size_t);
typedef int (*fmi3DoStepT)(void *, double, double, bool, bool *, bool *, bool *, double *);

#define FAIL(call) do { *fail_sample = n; *fail_call = (call); return status; } while (0)

int cosim_run_fmi2(void *set_real, void *get_real, void *do_step, void *exit_init, void *c,
                   const unsigned int *vr_in, size_t n_in, const unsigned int *vr_out, size_t n_out,
                   const double *u, double *y, int64_t n_samples, double t0, double h,
                   int64_t *fail_sample, int *fail_call) {
    fmi2SetRealT set = (fmi2SetRealT)set_real;
    fmi2GetRealT get = (fmi2GetRealT)get_real;
    fmi2DoStepT step = (fmi2DoStepT)do_step;
    fmiExitInitT exit_ = (fmiExitInitT)exit_init;
    int status;
    for (int64_t n = 0; n < n_samples; n++) {
        if ((status = set(c, vr_in, n_in, u + n * (int64_t)n_in)) > 1) FAIL(0);
        if (n == 0 && (status = exit_(c)) > 1) FAIL(1);
        if ((status = get(c, vr_out, n_out, y + n * (int64_t)n_out)) > 1) FAIL(2);
        if (n < n_samples - 1 && (status = step(c, t0 + (double)n * h, h, 1)) > 1) FAIL(3);
    }
    return 0;
}

int cosim_run_fmi3(void *set_float64, void *get_float64, void *do_step, void *exit_init, void *c,
                   const uint32_t *vr_in, size_t n_in, const uint32_t *vr_out, size_t n_out,
                   const double *u, double *y, int64_t n_samples, double t0, double h,
                   int64_t *fail_sample, int *fail_call) {
    fmi3SetFloat64T set = (fmi3SetFloat64T)set_float64;
    fmi3GetFloat64T get = (fmi3GetFloat64T)get_float64;
    fmi3DoStepT step = (fmi3DoStepT)do_step;
    fmiExitInitT exit_ = (fmiExitInitT)exit_init;
    bool event = false, terminate = false, early = false;
    double last = 0.0;
    int status;
    for (int64_t n = 0; n < n_samples; n++) {
        if ((status = set(c, vr_in, n_in, u + n * (int64_t)n_in, n_in)) > 1) FAIL(0);
        if (n == 0 && (status = exit_(c)) > 1) FAIL(1);
        if ((status = get(c, vr_out, n_out, y + n * (int64_t)n_out, n_out)) > 1) FAIL(2);
        if (n < n_samples - 1 &&
            (status = step(c, t0 + (double)n * h, h, true, &event, &terminate, &early, &last)) > 1) FAIL(3);
    }
    return 0;
}

/* F-NOILC offline pass, backwards from K(T) = 0, T = n - 1 (Ratcliffe et al. (2), (5)-(9)), for
 * x+ = A x + B u, y = C x with one input and one output; row-major A (nx x nx), B and C (nx).
 * With s = B'K B + r (a scalar):
 *     K(t)      = A'K A + q C'C - (A'K B)(B'K A) / s           (K = K(t+1) on the right)
 *     alpha(t)  = (I + K B B'/r)^-1 = I - (K B) B' / s         (Sherman-Morrison)
 *     beta(t)   = alpha A',  gamma(t) = q alpha C',  lambda(t) = (B'K A) / s
 * beta: n x nx x nx, gamma and lam: n x nx. Work space: 4 nx^2 + 4 nx doubles from the caller. */
void cosim_fnoilc_riccati(const double *A, const double *B, const double *C, double q, double r,
                          int64_t n, int nx, double *beta, double *gamma, double *lam, double *work) {
    double *K = work, *KA = K + nx * nx, *Kn = KA + nx * nx, *alpha = Kn + nx * nx;
    double *KB = alpha + nx * nx, *BKA = KB + nx, *AKB = BKA + nx;
    for (int i = 0; i < nx * nx; i++) K[i] = KA[i] = 0.0;    /* K(T) = 0 */
    for (int i = 0; i < nx; i++) KB[i] = 0.0;
    double s = r;                                             /* KA, KB, s always belong to the current K */
    for (int64_t t = n - 1; t >= 0; t--) {
        if (t < n - 1) {
            /* BKA = B'K A (row), AKB = A'K B (column) */
            for (int j = 0; j < nx; j++) {
                double acc = 0.0, acc2 = 0.0;
                for (int l = 0; l < nx; l++) {
                    acc += B[l] * KA[l * nx + j];
                    acc2 += A[l * nx + j] * KB[l];
                }
                BKA[j] = acc;
                AKB[j] = acc2;
            }
            for (int i = 0; i < nx; i++)
                for (int j = 0; j < nx; j++) {
                    double acc = 0.0;
                    for (int l = 0; l < nx; l++) acc += A[l * nx + i] * KA[l * nx + j];
                    Kn[i * nx + j] = acc + q * C[i] * C[j] - AKB[i] * BKA[j] / s;
                }
            for (int i = 0; i < nx * nx; i++) K[i] = Kn[i];
            /* refresh KA, KB and s for the new K(t) */
            for (int i = 0; i < nx; i++) {
                double kb = 0.0;
                for (int j = 0; j < nx; j++) {
                    double acc = 0.0;
                    for (int l = 0; l < nx; l++) acc += K[i * nx + l] * A[l * nx + j];
                    KA[i * nx + j] = acc;
                    kb += K[i * nx + j] * B[j];
                }
                KB[i] = kb;
            }
            s = r;
            for (int i = 0; i < nx; i++) s += B[i] * KB[i];
        }
        double *bt = beta + t * nx * nx, *gt = gamma + t * nx, *lt = lam + t * nx;
        for (int i = 0; i < nx; i++)
            for (int j = 0; j < nx; j++) alpha[i * nx + j] = (i == j ? 1.0 : 0.0) - KB[i] * B[j] / s;
        for (int i = 0; i < nx; i++) {
            double g = 0.0;
            for (int j = 0; j < nx; j++) {
                double acc = 0.0;
                for (int l = 0; l < nx; l++) acc += alpha[i * nx + l] * A[j * nx + l];   /* (alpha A')_ij */
                bt[i * nx + j] = acc;
                g += alpha[i * nx + j] * C[j];
            }
            gt[i] = q * g;
        }
        for (int j = 0; j < nx; j++) {
            double acc = 0.0;
            for (int l = 0; l < nx; l++) acc += B[l] * KA[l * nx + j];
            lt[j] = acc / s;
        }
    }
}

/* xi(t) = beta(t) xi(t+1) + gamma(t) e(t+1), backwards from xi(n-1) = 0 (Ratcliffe et al. (8)). */
void cosim_fnoilc_xi(const double *beta, const double *gamma, const double *e, int64_t n, int nx, double *xi) {
    for (int i = 0; i < nx; i++) xi[(n - 1) * nx + i] = 0.0;
    for (int64_t t = n - 2; t >= 0; t--) {
        const double *bt = beta + t * nx * nx, *gt = gamma + t * nx, *next = xi + (t + 1) * nx;
        double *x = xi + t * nx, et = e[t + 1];
        for (int i = 0; i < nx; i++) {
            double acc = 0.0;
            for (int j = 0; j < nx; j++) acc += bt[i * nx + j] * next[j];
            x[i] = acc + gt[i] * et;
        }
    }
}
