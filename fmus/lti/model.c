/* lti: y = num/den u realized in observer canonical form; continuous plants are held exactly by a
 * zero-order hold over each communication step (matrix exponential), discrete ones stepped per Ts.
 * The model-exchange build exposes x (LTI_MAX_ORDER states, those past the order stay 0) and
 * dx/dt = A x + B u; the importer integrates it. */
#include <math.h>
#include <string.h>

#include "cosim_fmu.h"
#include "linalg.h"

int model_initialize(Instance *m) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    int n = p->order;
    for (int i = n + 1; i < 11; i++) {
        if (p->num[i] != 0.0 || p->den[i] != 0.0) {
            inst_log(m, ST_ERROR, "logStatusError",
                     "order = %d but num[%d] = %g, den[%d] = %g: coefficients past the order must be 0", n, i,
                     p->num[i], i, p->den[i]);
            return ST_ERROR;
        }
    }
    if (p->den[0] == 0.0) {
        inst_log(m, ST_ERROR, "logStatusError", "den[0] must be non-zero (it is the leading coefficient of order %d)", n);
        return ST_ERROR;
    }
    if (m->model_exchange && p->discrete) {
        inst_log(m, ST_ERROR, "logStatusError",
                 "a discrete plant (discrete = true) has no continuous states to integrate: run it as "
                 "co-simulation, or set discrete = false for model exchange");
        return ST_ERROR;
    }
    s->n = n;
    s->D = p->num[0] / p->den[0];
    memset(s->A, 0, sizeof s->A);
    for (int i = 0; i < n; i++) {
        double a = p->den[i + 1] / p->den[0];
        s->A[i * n] = -a;
        if (i + 1 < n) s->A[i * n + i + 1] = 1.0;
        s->B[i] = p->num[i + 1] / p->den[0] - s->D * a;
    }
    memset(s->x, 0, sizeof s->x);
    s->h_discretized = 0.0;
    if (p->discrete) {
        memcpy(s->Ad, s->A, sizeof s->A);
        memcpy(s->Bd, s->B, sizeof s->B);
    }
    return ST_OK;
}

void model_outputs(Instance *m) {
    ModelData *p = &m->d;
    p->y = p->s.x[0] + p->s.D * p->u;
}

static void advance(ModelState *s, double u) {
    double x[LTI_MAX_ORDER];
    int n = s->n;
    for (int i = 0; i < n; i++) {
        x[i] = s->Bd[i] * u;
        for (int k = 0; k < n; k++) x[i] += s->Ad[i * n + k] * s->x[k];
    }
    memcpy(s->x, x, sizeof(double) * n);
}

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    if (p->discrete) {
        long count = inst_samples_per_step(m, h, p->Ts);
        if (count < 0) return ST_ERROR;
        for (long j = 0; j < count; j++) advance(s, p->u);
        return ST_OK;
    }
    if (h != s->h_discretized) {
        if (zoh_discretize(s->n, 1, s->A, s->B, h, s->Ad, s->Bd)) {
            inst_log(m, ST_ERROR, "logStatusError", "cannot discretize a plant of order %d", s->n);
            return ST_ERROR;
        }
        s->h_discretized = h;
    }
    advance(s, p->u);
    return ST_OK;
}

#ifdef MODEL_NSTATES
typedef char states_in_variables_toml_equal_LTI_MAX_ORDER[MODEL_NSTATES == LTI_MAX_ORDER ? 1 : -1];

void model_get_states(Instance *m, double x[]) { memcpy(x, m->d.s.x, sizeof(double) * MODEL_NSTATES); }

void model_set_states(Instance *m, const double x[]) { memcpy(m->d.s.x, x, sizeof(double) * MODEL_NSTATES); }

void model_derivatives(Instance *m, double dx[]) {
    const ModelState *s = &m->d.s;
    int n = s->n;
    for (int i = 0; i < MODEL_NSTATES; i++) {
        dx[i] = 0.0;
        if (i >= n) continue;
        dx[i] = s->B[i] * m->d.u;
        for (int k = 0; k < n; k++) dx[i] += s->A[i * n + k] * s->x[k];
    }
}
#endif
