/* gain_array: n independent first-order channels, x_i <- a x_i + b g_i u_i, y_i = x_i. */
#include <string.h>

#include "cosim_fmu.h"

int model_initialize(Instance *m) {
    if (m->d.n < 1 || m->d.n > 4) {
        inst_log(m, ST_ERROR, "logStatusError", "n must lie in [1, 4] but was %d", m->d.n);
        return ST_ERROR;
    }
    memset(m->d.s.x, 0, sizeof m->d.s.x);
    return ST_OK;
}

void model_outputs(Instance *m) {
    for (int i = 0; i < 4; i++) m->d.y[i] = i < m->d.n ? m->d.s.x[i] : 0.0;
}

int model_step(Instance *m, double h) {
    (void)h;
    for (int i = 0; i < m->d.n; i++) m->d.s.x[i] = m->d.a * m->d.s.x[i] + m->d.b * m->d.g[i] * m->d.u[i];
    return ST_OK;
}
