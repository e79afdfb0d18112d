/* cosim's native inner loops, compiled on first use by cosim.fmu.native (no headers beyond libc).
 *
 * 1. Trial stepping: one call runs a whole trial over an FMU's own function pointers, exactly as
 *    FmuPlant._samples does from Python: set the inputs of sample n, (n == 0: exit initialization
 *    mode), get the outputs of sample n, and, before the next sample, doStep(t0 + n*h, h).
 *    The FMI function types are declared here with plain C types (FMI 2.0: fmi2Real = double,
 *    fmi2ValueReference = unsigned int, fmi2Boolean = int; FMI 3.0: fmi3Float64 = double,
 *    fmi3ValueReference = uint32_t, fmi3Boolean = bool).
 * 2. F-NOILC's Riccati pass and xi recursion (cosim.learners.norm_optimal), single input per channel.
 * 3. F-NOILC's in-trial state feedback and observer (norm_optimal._Policy) inside the trial loop of 1,
 *    and the same policy replayed over recorded outputs (for --resume).
 *
 * Status convention of the steppers: returns the first FMI status > 1 (warning is not a failure, as
 * in fmpy) or 0; *fail_sample and *fail_call say where (call: 0 set, 1 exitInit, 2 get, 3 doStep).
 *
 * Chunks: a stepper runs samples n_begin .. n_end - 1 of a trial of n_samples samples (0 and
 * n_samples: the whole trial).  The FMU keeps its state between calls and every sample depends only
 * on its global index n, so consecutive chunks give the unchunked trial bit for bit; the caller
 * (cosim.fmu.native.Stepper) returns to Python between chunks, where Ctrl-C and SIGTERM are handled. */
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
                   int64_t n_begin, int64_t n_end, int64_t *fail_sample, int *fail_call) {
    fmi2SetRealT set = (fmi2SetRealT)set_real;
    fmi2GetRealT get = (fmi2GetRealT)get_real;
    fmi2DoStepT step = (fmi2DoStepT)do_step;
    fmiExitInitT exit_ = (fmiExitInitT)exit_init;
    int status;
    for (int64_t n = n_begin; n < n_end; n++) {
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
                   int64_t n_begin, int64_t n_end, int64_t *fail_sample, int *fail_call) {
    fmi3SetFloat64T set = (fmi3SetFloat64T)set_float64;
    fmi3GetFloat64T get = (fmi3GetFloat64T)get_float64;
    fmi3DoStepT step = (fmi3DoStepT)do_step;
    fmiExitInitT exit_ = (fmiExitInitT)exit_init;
    bool event = false, terminate = false, early = false;
    double last = 0.0;
    int status;
    for (int64_t n = n_begin; n < n_end; n++) {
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

/* 3. F-NOILC's in-trial policy (norm_optimal._Policy), per channel i driving FMU input i from measured
 *    output i, with the same operation order as the numpy expressions it mirrors:
 *      input(t):   x_trial[t] = x_hat;  t < N-1 and not trial 0:
 *                  u[t,i] = (u_prev[t,i] - lam[t].(x_hat - x_prev[t])) + omega.xi[t]
 *      observe(t): x_hat = (A x_hat + B u[t,i]) + Lo (y[i] - C.x_hat)
 *    Every dot product sums j = 0..nx-1 from 0.0 in order; numpy hands its dot and matrix-vector
 *    products to BLAS, whose kernels sum in another (CPU-dependent) order, so the two paths agree to
 *    rounding (~1e-15 relative per sample), not bit for bit. u_prev and u are (N, c) row-major. */
typedef struct {
    int64_t nx;
    const double *A, *B, *C, *Lo, *omega;          /* nx*nx, nx, nx, nx, nx */
    const double *lam, *xi, *x_prev;               /* N*nx each */
    double *x_trial;                               /* N*nx, written */
    double *x_hat;                                 /* nx, the estimate, updated in place */
    double *work;                                  /* nx */
} cosim_fnoilc_channel;

static void fnoilc_input(const cosim_fnoilc_channel *chs, int c, int64_t t, int64_t n_samples, int first,
                         const double *u_prev, double *u) {
    for (int i = 0; i < c; i++) {
        const cosim_fnoilc_channel *ch = chs + i;
        const int64_t nx = ch->nx;
        const double *lam = ch->lam + t * nx, *xp = ch->x_prev + t * nx, *xi = ch->xi + t * nx;
        double *xt = ch->x_trial + t * nx;
        for (int64_t j = 0; j < nx; j++) xt[j] = ch->x_hat[j];
        if (!first && t < n_samples - 1) {
            double d = 0.0, o = 0.0;
            for (int64_t j = 0; j < nx; j++) d += lam[j] * (ch->x_hat[j] - xp[j]);
            for (int64_t j = 0; j < nx; j++) o += ch->omega[j] * xi[j];
            u[t * c + i] = (u_prev[t * c + i] - d) + o;
        }
    }
}

static void fnoilc_observe(const cosim_fnoilc_channel *chs, int c, int64_t t, const double *u, const double *y) {
    for (int i = 0; i < c; i++) {
        const cosim_fnoilc_channel *ch = chs + i;
        const int64_t nx = ch->nx;
        const double *x = ch->x_hat;
        double cx = 0.0;
        for (int64_t j = 0; j < nx; j++) cx += ch->C[j] * x[j];
        const double innovation = y[i] - cx, ut = u[t * c + i];
        for (int64_t r = 0; r < nx; r++) {
            double ax = 0.0;
            for (int64_t j = 0; j < nx; j++) ax += ch->A[r * nx + j] * x[j];
            ch->work[r] = (ax + ch->B[r] * ut) + ch->Lo[r] * innovation;
        }
        for (int64_t r = 0; r < nx; r++) ch->x_hat[r] = ch->work[r];
    }
}

/* One trial of the FMU under the policy: row n of the applied input is offset[n] + u[n] (offset and
 * applied are N x n_in, n_in == c); the measured output of channel i is column i of the recorded y. */
#define FNOILC_INPUT(n)                                                                            \
    do {                                                                                           \
        fnoilc_input(chs, c, (n), n_samples, first, u_prev, u);                                    \
        for (size_t i = 0; i < n_in; i++)                                                          \
            applied[(n) * (int64_t)n_in + i] = offset[(n) * (int64_t)n_in + i] + u[(n) * (int64_t)c + i]; \
    } while (0)

int cosim_fnoilc_trial_fmi2(void *set_real, void *get_real, void *do_step, void *exit_init, void *comp,
                            const unsigned int *vr_in, size_t n_in, const unsigned int *vr_out, size_t n_out,
                            const double *offset, double *applied, double *y, int64_t n_samples, double t0,
                            double h, const cosim_fnoilc_channel *chs, int c, int first, const double *u_prev,
                            double *u, int64_t n_begin, int64_t n_end, int64_t *fail_sample, int *fail_call) {
    fmi2SetRealT set = (fmi2SetRealT)set_real;
    fmi2GetRealT get = (fmi2GetRealT)get_real;
    fmi2DoStepT step = (fmi2DoStepT)do_step;
    fmiExitInitT exit_ = (fmiExitInitT)exit_init;
    int status;
    for (int64_t n = n_begin; n < n_end; n++) {
        FNOILC_INPUT(n);
        if ((status = set(comp, vr_in, n_in, applied + n * (int64_t)n_in)) > 1) FAIL(0);
        if (n == 0 && (status = exit_(comp)) > 1) FAIL(1);
        if ((status = get(comp, vr_out, n_out, y + n * (int64_t)n_out)) > 1) FAIL(2);
        fnoilc_observe(chs, c, n, u, y + n * (int64_t)n_out);
        if (n < n_samples - 1 && (status = step(comp, t0 + (double)n * h, h, 1)) > 1) FAIL(3);
    }
    return 0;
}

int cosim_fnoilc_trial_fmi3(void *set_float64, void *get_float64, void *do_step, void *exit_init, void *comp,
                            const uint32_t *vr_in, size_t n_in, const uint32_t *vr_out, size_t n_out,
                            const double *offset, double *applied, double *y, int64_t n_samples, double t0,
                            double h, const cosim_fnoilc_channel *chs, int c, int first, const double *u_prev,
                            double *u, int64_t n_begin, int64_t n_end, int64_t *fail_sample, int *fail_call) {
    fmi3SetFloat64T set = (fmi3SetFloat64T)set_float64;
    fmi3GetFloat64T get = (fmi3GetFloat64T)get_float64;
    fmi3DoStepT step = (fmi3DoStepT)do_step;
    fmiExitInitT exit_ = (fmiExitInitT)exit_init;
    bool event = false, terminate = false, early = false;
    double last = 0.0;
    int status;
    for (int64_t n = n_begin; n < n_end; n++) {
        FNOILC_INPUT(n);
        if ((status = set(comp, vr_in, n_in, applied + n * (int64_t)n_in, n_in)) > 1) FAIL(0);
        if (n == 0 && (status = exit_(comp)) > 1) FAIL(1);
        if ((status = get(comp, vr_out, n_out, y + n * (int64_t)n_out, n_out)) > 1) FAIL(2);
        fnoilc_observe(chs, c, n, u, y + n * (int64_t)n_out);
        if (n < n_samples - 1 &&
            (status = step(comp, t0 + (double)n * h, h, true, &event, &terminate, &early, &last)) > 1) FAIL(3);
    }
    return 0;
}

/* The policy over recorded measured outputs (N x n_meas), without a plant: what --resume replays. */
void cosim_fnoilc_replay(const double *measured, size_t n_meas, int64_t n_samples, const cosim_fnoilc_channel *chs,
                         int c, int first, const double *u_prev, double *u) {
    for (int64_t n = 0; n < n_samples; n++) {
        fnoilc_input(chs, c, n, n_samples, first, u_prev, u);
        fnoilc_observe(chs, c, n, u, measured + n * (int64_t)n_meas);
    }
}

/* 4. A system of FMUs (cosim.fmu.system_native, the master of cosim.fmu.master): samples n_begin ..
 *    n_end - 1 of a trial over every component's function pointers, with the master's tables.
 *    Per component c: fmi[c] (2 or 3), its four FMI calls and instance, factor[c] (its step in system
 *    steps).  Op tables (5 int64 each: kind 0 set / 1 get, component, first entry, entry count, 1 when
 *    it is the component's last set of the sample, after which sample 0 exits initialization mode):
 *    gs (the Gauss-Seidel order) and jac (per component one set of all its inputs and one get of all
 *    its outputs).  A set entry k: e_vr[k] and where its value comes from, e_kind[k] = 0 e_const[k],
 *    1 values[e_a[k]] (a connection), 2 u[n, e_a[k]] (an ILC input), 3 r[n, e_a[k]] (the reference),
 *    plus u[n, add_cols[i]] for i in e_add0[k] .. e_add0[k] + e_addn[k] - 1 (ILC added onto it).  A
 *    get entry k: g_vr[k] into values[g_slot[k]].  values (n_values) holds every output, held between
 *    a slower component's steps; frozen and buf are work space of n_values doubles.  Row n of y is
 *    values after sample n.  Status: the first FMI status > 1; *fail_comp, *fail_sample, *fail_call
 *    (0 set, 1 exitInit, 2 get, 3 doStep) say where. */
/* One op of a pass, resolved once per call: the component's FMI call and instance, its entries, and
 * whether the entries allow the short path (a set with nothing added onto any entry; a get whose
 * values land in consecutive slots, read straight into them). */
typedef struct {
    int set, fmi, exits, plain;
    int64_t comp, first, count;
    void *fn, *inst;
    double *direct;     /* a get into consecutive slots: values + its first slot, else NULL */
} sys_op;

static int sys_set(int fmi, void *fn, void *c, const uint32_t *vr, size_t n, const double *v) {
    if (fmi == 2) return ((fmi2SetRealT)fn)(c, (const unsigned int *)vr, n, v);
    return ((fmi3SetFloat64T)fn)(c, vr, n, v, n);
}

static int sys_get(int fmi, void *fn, void *c, const uint32_t *vr, size_t n, double *v) {
    if (fmi == 2) return ((fmi2GetRealT)fn)(c, (const unsigned int *)vr, n, v);
    return ((fmi3GetFloat64T)fn)(c, vr, n, v, n);
}

static void sys_resolve(const int64_t *table, int64_t n_ops, sys_op *out, const int64_t *fmi, void **set_fn,
                        void **get_fn, void **inst, const int64_t *e_addn, const int64_t *g_slot, double *values) {
    for (int64_t o = 0; o < n_ops; o++) {
        const int64_t *op = table + 5 * o;
        sys_op *r = out + o;
        r->set = op[0] == 0;
        r->comp = op[1];
        r->first = op[2];
        r->count = op[3];
        r->exits = (int)op[4];
        r->fmi = (int)fmi[op[1]];
        r->fn = r->set ? set_fn[op[1]] : get_fn[op[1]];
        r->inst = inst[op[1]];
        r->plain = 1;
        r->direct = NULL;
        if (r->set) {
            for (int64_t k = r->first; k < r->first + r->count; k++)
                if (e_addn[k] != 0) r->plain = 0;
        } else if (r->count > 0) {
            int consecutive = 1;
            for (int64_t k = 1; k < r->count; k++)
                if (g_slot[r->first + k] != g_slot[r->first] + k) consecutive = 0;
            if (consecutive) r->direct = values + g_slot[r->first];
        }
    }
}

#define SFAIL(comp, call) do { *fail_comp = (comp); *fail_sample = n; *fail_call = (call); return status; } while (0)

int cosim_system_run(int64_t n_comp, const int64_t *fmi, void **set_fn, void **get_fn, void **step_fn,
                     void **exit_fn, void **inst, const int64_t *factor,
                     const int64_t *gs, int64_t n_gs, const int64_t *jac, int64_t n_jac, int jacobi,
                     const uint32_t *e_vr, const int64_t *e_kind, const int64_t *e_a, const double *e_const,
                     const int64_t *e_add0, const int64_t *e_addn, const int64_t *add_cols,
                     const uint32_t *g_vr, const int64_t *g_slot, double *values, int64_t n_values,
                     double *frozen, double *buf, const double *u, int64_t n_u, const double *r, int64_t n_r,
                     double *y, int64_t n_samples, double t0, double h, int64_t n_begin, int64_t n_end,
                     int64_t *fail_comp, int64_t *fail_sample, int *fail_call) {
    int status;
    int64_t n = n_begin;
    int64_t due[n_comp > 0 ? n_comp : 1];   /* n % factor[c], kept without a division per call */
    int64_t last[n_comp > 0 ? n_comp : 1];  /* the last sample after which component c steps */
    for (int64_t c = 0; c < n_comp; c++) {
        due[c] = n_begin % factor[c];
        last[c] = n_samples - 1 - factor[c];
    }
    sys_op gs_ops[n_gs > 0 ? n_gs : 1], jac_ops[n_jac > 0 ? n_jac : 1];
    sys_resolve(gs, n_gs, gs_ops, fmi, set_fn, get_fn, inst, e_addn, g_slot, values);
    sys_resolve(jac, n_jac, jac_ops, fmi, set_fn, get_fn, inst, e_addn, g_slot, values);
    /* a set entry's value is base[kind][index]: kind 0 a constant (its own entry), 1 a connection
     * (values, or the frozen copy under Jacobi), 2 the ILC input row, 3 the reference row */
    int64_t n_entries = 0;
    for (int64_t o = 0; o < n_gs; o++)
        if (gs_ops[o].set && gs_ops[o].first + gs_ops[o].count > n_entries) n_entries = gs_ops[o].first + gs_ops[o].count;
    for (int64_t o = 0; o < n_jac; o++)
        if (jac_ops[o].set && jac_ops[o].first + jac_ops[o].count > n_entries) n_entries = jac_ops[o].first + jac_ops[o].count;
    int kind[n_entries > 0 ? n_entries : 1];
    int64_t index[n_entries > 0 ? n_entries : 1];
    for (int64_t k = 0; k < n_entries; k++) {
        kind[k] = (int)e_kind[k];
        index[k] = (kind[k] >= 1 && kind[k] <= 3) ? e_a[k] : k;
        if (kind[k] < 0 || kind[k] > 3) kind[k] = 0;
    }
    for (; n < n_end; n++) {
        const double *urow = u + n * n_u, *rrow = r + n * n_r;
        int gauss = n == 0 || !jacobi;
        const sys_op *ops = gauss ? gs_ops : jac_ops;
        int64_t n_ops = gauss ? n_gs : n_jac;
        int phases = gauss ? 1 : 3;
        for (int phase = 0; phase < phases; phase++) {
            /* Gauss-Seidel: one pass in order.  Jacobi: 0 gets (the exchange), 1 sets from the
             * values frozen after it, 2 gets (the record). */
            if (phases == 3 && phase == 1)
                for (int64_t i = 0; i < n_values; i++) frozen[i] = values[i];
            const double *base[4] = {e_const, phases == 3 ? frozen : values, urow, rrow};
            for (int64_t o = 0; o < n_ops; o++) {
                const sys_op *op = ops + o;
                int64_t c = op->comp, first = op->first, count = op->count;
                if (due[c] != 0 || count == 0) continue;
                if (op->set) {
                    if (phases == 3 && phase != 1) continue;
                    for (int64_t k = 0; k < count; k++) buf[k] = base[kind[first + k]][index[first + k]];
                    if (!op->plain)
                        for (int64_t k = 0; k < count; k++)
                            for (int64_t i = e_add0[first + k]; i < e_add0[first + k] + e_addn[first + k]; i++)
                                buf[k] += urow[add_cols[i]];
                    if ((status = sys_set(op->fmi, op->fn, op->inst, e_vr + first, (size_t)count, buf)) > 1)
                        SFAIL(c, 0);
                    if (n == 0 && op->exits && (status = ((fmiExitInitT)exit_fn[c])(op->inst)) > 1) SFAIL(c, 1);
                } else {
                    if (phases == 3 && phase == 1) continue;
                    if (op->direct) {
                        if ((status = sys_get(op->fmi, op->fn, op->inst, g_vr + first, (size_t)count, op->direct)) > 1)
                            SFAIL(c, 2);
                    } else {
                        if ((status = sys_get(op->fmi, op->fn, op->inst, g_vr + first, (size_t)count, buf)) > 1)
                            SFAIL(c, 2);
                        for (int64_t k = 0; k < count; k++) values[g_slot[first + k]] = buf[k];
                    }
                }
            }
        }
        double *row = y + n * n_values;
        for (int64_t i = 0; i < n_values; i++) row[i] = values[i];
        double t = t0 + (double)n * h;
        for (int64_t c = 0; c < n_comp; c++) {
            int64_t active = due[c] == 0;
            due[c] = due[c] + 1 == factor[c] ? 0 : due[c] + 1;
            if (!active || n > last[c]) continue;
            double hc = (double)factor[c] * h;
            if (fmi[c] == 2) status = ((fmi2DoStepT)step_fn[c])(inst[c], t, hc, 1);
            else {
                bool event = false, terminate = false, early = false;
                double stopped = 0.0;
                status = ((fmi3DoStepT)step_fn[c])(inst[c], t, hc, true, &event, &terminate, &early, &stopped);
            }
            if (status > 1) SFAIL(c, 3);
        }
    }
    return 0;
}
