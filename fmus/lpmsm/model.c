/* lpmsm: a linear permanent-magnet synchronous motor (Butcher, Karimi & Longchamp, sec. 5.2) under a
 * two-degree-of-freedom position controller at Ts: reference model, feedforward from its derivatives,
 * PID on the encoder position.  Physics between samples: the current loop is integrated exactly
 * (its input is held), the nonlinear mechanics by fixed-step RK4 substeps. */
#include <math.h>
#include <string.h>

#include "cosim_fmu.h"
#include "linalg.h"

#define TWO_PI 6.283185307179586

int model_initialize(Instance *m) {
    ModelData *p = &m->d;
    ModelState *s = &p->s;
    double w1 = TWO_PI * p->f_1, w2 = TWO_PI * p->f_2;
    /* (s^2 + 2 zeta_1 w1 s + w1^2)(s^2 + 2 zeta_2 w2 s + w2^2) = s^4 + a3 s^3 + a2 s^2 + a1 s + a0 */
    double b1 = 2.0 * p->zeta_1 * w1, c1 = w1 * w1, b2 = 2.0 * p->zeta_2 * w2, c2 = w2 * w2;
    double a3 = b1 + b2, a2 = c1 + c2 + b1 * b2, a1 = b1 * c2 + b2 * c1, a0 = c1 * c2;
    /* Chain of integrators: the state is r_m and its first three derivatives, r_m'''' = a0 (r - r_m) - ... */
    double A[16] = {
        0.0, 1.0, 0.0, 0.0,
        0.0, 0.0, 1.0, 0.0,
        0.0, 0.0, 0.0, 1.0,
        -a0, -a1, -a2, -a3,
    };
    double B[4] = {0.0, 0.0, 0.0, a0};
    if (zoh_discretize(4, 1, A, B, p->Ts, s->Adm, s->Bdm) || zoh_discretize(4, 1, A, B, 0.5 * p->Ts, s->Adh, s->Bdh)) {
        inst_log(m, ST_ERROR, "logStatusError", "cannot discretize the reference model");
        return ST_ERROR;
    }
    if (p->saturation_on && !(p->F_max > 0.0)) {
        inst_log(m, ST_ERROR, "logStatusError", "F_max must be > 0 while saturation_on is true but was %g", p->F_max);
        return ST_ERROR;
    }
    s->i_max = p->F_max / p->K_f;
    s->x = p->x_0;
    s->v = 0.0;
    s->i = 0.0;
    memset(s->xm, 0, sizeof s->xm);
    s->xm[0] = p->x_0;
    s->I = 0.0;
    s->D = 0.0;
    s->e_prev = 0.0;
    return ST_OK;
}

/* The encoder's reading of position x: the nearest multiple of the resolution (none when 0). */
static double encoder(const ModelData *p, double x) {
    double q = p->encoder_resolution;
    return q > 0.0 ? q * floor(x / q + 0.5) : x;
}

void model_outputs(Instance *m) {
    ModelData *p = &m->d;
    p->position = p->s.x;
    p->encoder_position = encoder(p, p->s.x);
    p->motor_force = p->K_f * p->s.i;
}

/* The controller at one sample: the current command held until the next one.  Advances its memory. */
static double controller(ModelData *p) {
    ModelState *s = &p->s;
    double r = p->position_reference;
    double e = s->xm[0] - encoder(p, s->x);
    double a = p->T_f / (p->T_f + p->Ts);
    s->D = a * s->D + p->K_d / (p->T_f + p->Ts) * (e - s->e_prev);
    s->e_prev = e;
    double I = s->I + p->K_i * p->Ts * e;
    /* Feedforward: inverse of the nominal linear plant on the reference model, half a sample ahead
     * (the middle of the interval over which the command is held). */
    double xh[4];
    for (int k = 0; k < 4; k++) {
        xh[k] = s->Bdh[k] * r;
        for (int j = 0; j < 4; j++) xh[k] += s->Adh[k * 4 + j] * s->xm[j];
    }
    double i_ff = p->K_fv * xh[1] + p->K_fa * xh[2] + p->K_fj * xh[3] + p->K_fc * tanh(xh[1] / p->v_s);
    double i_c = i_ff + p->K_p * e + I + s->D;
    if (p->saturation_on && fabs(i_c) > s->i_max) {
        i_c = copysign(s->i_max, i_c); /* clamping anti-windup: the integral holds while saturated */
    } else {
        s->I = I;
    }
    double xm[4];
    for (int k = 0; k < 4; k++) {
        xm[k] = s->Bdm[k] * r;
        for (int j = 0; j < 4; j++) xm[k] += s->Adm[k * 4 + j] * s->xm[j];
    }
    memcpy(s->xm, xm, sizeof xm);
    return i_c;
}

/* Acceleration of the carriage at position x, velocity v, current i. */
static double acceleration(const ModelData *p, double x, double v, double i) {
    double f = p->K_f * i - p->c_v * v;
    if (p->coulomb_on) f -= p->F_c * tanh(v / p->v_s);
    if (p->cogging_on) f -= p->F_cog * sin(TWO_PI * x / p->pitch);
    return f / p->M;
}

/* One controller sample: current i(t) = i_c + (i_0 - i_c) e^{-t/tau_i} exactly, (x, v) by RK4. */
static void advance(ModelData *p, double i_c) {
    ModelState *s = &p->s;
    int n = p->n_sub;
    double h = p->Ts / n, di = s->i - i_c;
    double x = s->x, v = s->v;
    for (int j = 0; j < n; j++) {
        double t = j * h;
        double i0 = i_c + di * exp(-t / p->tau_i);
        double im = i_c + di * exp(-(t + 0.5 * h) / p->tau_i);
        double i1 = i_c + di * exp(-(t + h) / p->tau_i);
        double k1x = v, k1v = acceleration(p, x, v, i0);
        double k2x = v + 0.5 * h * k1v, k2v = acceleration(p, x + 0.5 * h * k1x, k2x, im);
        double k3x = v + 0.5 * h * k2v, k3v = acceleration(p, x + 0.5 * h * k2x, k3x, im);
        double k4x = v + h * k3v, k4v = acceleration(p, x + h * k3x, k4x, i1);
        x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
        v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
    }
    s->x = x;
    s->v = v;
    s->i = i_c + di * exp(-p->Ts / p->tau_i);
}

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    long n = inst_samples_per_step(m, h, p->Ts);
    if (n < 0) return ST_ERROR;
    for (long j = 0; j < n; j++) advance(p, controller(p));
    return ST_OK;
}
