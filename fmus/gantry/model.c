/* gantry: three independent axes G(s) = K prod(s - z) / prod(s - p), eqs. (12)-(14) of Ratcliffe et al.,
 * each realized as a series cascade of real first- and second-order sections and held exactly by a
 * zero-order hold; with Coulomb friction on, integrated by fixed-step RK4 instead. */
#include <math.h>
#include <string.h>

#include "cosim_fmu.h"
#include "linalg.h"

/* The variables of one axis, gathered so that the three axes share one code path. */
typedef struct {
    char name;
    double K;
    int nz, np;
    const double *zr, *zi, *pr, *pi;
    double friction, resolution, u;
    double *position;
} AxisView;

static AxisView axis_view(ModelData *p, int i) {
    switch (i) {
    case 0:
        return (AxisView){'x', p->K_x, p->n_zeros_x, p->n_poles_x, p->zeros_re_x, p->zeros_im_x, p->poles_re_x,
                          p->poles_im_x, p->friction_x, p->resolution_x, p->voltage_x, &p->position_x};
    case 1:
        return (AxisView){'y', p->K_y, p->n_zeros_y, p->n_poles_y, p->zeros_re_y, p->zeros_im_y, p->poles_re_y,
                          p->poles_im_y, p->friction_y, p->resolution_y, p->voltage_y, &p->position_y};
    default:
        return (AxisView){'z', p->K_z, p->n_zeros_z, p->n_poles_z, p->zeros_re_z, p->zeros_im_z, p->poles_re_z,
                          p->poles_im_z, p->friction_z, p->resolution_z, p->voltage_z, &p->position_z};
    }
}

/* One section of the cascade: gain * num(s) / den(s), num monic with the zeros given to it. */
typedef struct {
    int kind;       /* 1: real pole p1; 2: complex pair p1 +- j p2 (p2 > 0); 3: two real poles p1, p2 */
    double p1, p2;
    int deg, zdeg;  /* degrees of den and num */
    double num[3];  /* ascending powers of s */
    double gain;    /* product of the normalizers of its poles over those of its zeros */
} Section;

/* The normalizer m of a root r: (s - r)/m = 1 - s/r (m = -r), |r|^2 for a pair, 1 for r = 0.
 * With it every section without a root at 0 has unit DC gain and all sections are of size one. */
static double normalizer(double re, double im) {
    if (im > 0.0) return re * re + im * im;
    return re != 0.0 ? -re : 1.0;
}

static double section_size(const Section *s) {
    if (s->kind == 2) return hypot(s->p1, s->p2);
    if (s->kind == 3) return sqrt(fabs(s->p1 * s->p2));
    return fabs(s->p1);
}

static void multiply_zero(Section *s, double re, double im) {
    double *c = s->num, out[3] = {0.0, 0.0, 0.0};
    if (im > 0.0) { /* (s^2 - 2 re s + re^2 + im^2) */
        double b = -2.0 * re, a0 = re * re + im * im;
        for (int k = 0; k < 3; k++) {
            out[k] += a0 * c[k];
            if (k + 1 < 3) out[k + 1] += b * c[k];
            if (k + 2 < 3) out[k + 2] += c[k];
        }
        s->zdeg += 2;
    } else {        /* (s - re) */
        for (int k = 0; k < 3; k++) {
            out[k] += -re * c[k];
            if (k + 1 < 3) out[k + 1] += c[k];
        }
        s->zdeg += 1;
    }
    memcpy(c, out, sizeof out);
    s->gain /= normalizer(re, im);
}

/* State space of one section, states scaled to be of the size of the section's input at DC. */
static void section_ss(const Section *s, double *As, double *Bs, double *Cs, double *Ds) {
    double n0 = s->num[0], n1 = s->num[1], n2 = s->num[2], g = s->gain;
    if (s->kind == 1) {         /* dx/dt = p x + beta u,  y = c x + D u */
        double p = s->p1, beta = p != 0.0 ? fabs(p) : 1.0;
        As[0] = p;
        Bs[0] = beta;
        Cs[0] = g * (n0 + n1 * p) / beta;
        *Ds = g * n1;
    } else if (s->kind == 2) {  /* real modal form [[sigma, omega], [-omega, sigma]] */
        double sg = s->p1, w = s->p2, w2 = sg * sg + w * w, beta = sqrt(w2);
        double r1 = n1 + 2.0 * sg * n2, r0 = n0 - n2 * w2; /* num - n2 den */
        double c2 = r1, c1 = (r0 + c2 * sg) / w;
        As[0] = sg; As[1] = w; As[2] = -w; As[3] = sg;
        Bs[0] = 0.0; Bs[1] = beta;
        Cs[0] = g * c1 / beta; Cs[1] = g * c2 / beta;
        *Ds = g * n2;
    } else {                    /* two real poles in series: [[p1, 0], [s2, p2]] */
        double p1 = s->p1, p2 = s->p2;
        double s1 = p1 != 0.0 ? fabs(p1) : 1.0, s2 = p2 != 0.0 ? fabs(p2) : 1.0;
        double r1 = n1 + (p1 + p2) * n2, r0 = n0 - n2 * p1 * p2;
        double c1 = r1, c2 = r0 + r1 * p2;
        As[0] = p1; As[1] = 0.0; As[2] = s2; As[3] = p2;
        Bs[0] = s1; Bs[1] = 0.0;
        Cs[0] = g * c1 / s1; Cs[1] = g * c2 / (s1 * s2);
        *Ds = g * n2;
    }
}

/* An upper bound of the spectral radius: ||J^64||^(1/64) by repeated squaring, scaled to stay finite. */
static double spectral_bound(int n, const double *J) {
    double M[GANTRY_MAX_ORDER * GANTRY_MAX_ORDER], T[GANTRY_MAX_ORDER * GANTRY_MAX_ORDER];
    double log_scale = 0.0;
    memcpy(M, J, sizeof(double) * n * n);
    for (int step = 0; step < 6; step++) {
        double norm = 0.0;
        for (int i = 0; i < n; i++) {
            double row = 0.0;
            for (int j = 0; j < n; j++) row += fabs(M[i * n + j]);
            norm = fmax(norm, row);
        }
        if (norm == 0.0) return 0.0;
        for (int i = 0; i < n * n; i++) M[i] /= norm;
        log_scale = 2.0 * (log_scale + log(norm));
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) {
                double sum = 0.0;
                for (int k = 0; k < n; k++) sum += M[i * n + k] * M[k * n + j];
                T[i * n + j] = sum;
            }
        memcpy(M, T, sizeof(double) * n * n);
    }
    double norm = 0.0;
    for (int i = 0; i < n; i++) {
        double row = 0.0;
        for (int j = 0; j < n; j++) row += fabs(M[i * n + j]);
        norm = fmax(norm, row);
    }
    return norm == 0.0 ? 0.0 : exp((log_scale + log(norm)) / 64.0);
}

static int realize(Instance *m, const AxisView *v, GantryAxis *a, double friction_velocity) {
    Section sec[GANTRY_MAX_ENTRIES];
    int ns = 0, pole_deg = 0, zero_deg = 0;
    double K = v->K;
    for (int j = v->np; j < GANTRY_MAX_ENTRIES; j++)
        if (v->pr[j] != 0.0 || v->pi[j] != 0.0) {
            inst_log(m, ST_ERROR, "logStatusError",
                     "n_poles_%c = %d but poles_re_%c[%d] = %g, poles_im_%c[%d] = %g: entries past the count must be 0",
                     v->name, v->np, v->name, j, v->pr[j], v->name, j, v->pi[j]);
            return ST_ERROR;
        }
    for (int j = v->nz; j < GANTRY_MAX_ENTRIES; j++)
        if (v->zr[j] != 0.0 || v->zi[j] != 0.0) {
            inst_log(m, ST_ERROR, "logStatusError",
                     "n_zeros_%c = %d but zeros_re_%c[%d] = %g, zeros_im_%c[%d] = %g: entries past the count must be 0",
                     v->name, v->nz, v->name, j, v->zr[j], v->name, j, v->zi[j]);
            return ST_ERROR;
        }
    for (int j = 0; j < v->np; j++) {
        Section s = {v->pi[j] > 0.0 ? 2 : 1, v->pr[j], v->pi[j], v->pi[j] > 0.0 ? 2 : 1, 0, {1.0, 0.0, 0.0}, 1.0};
        s.gain = normalizer(v->pr[j], v->pi[j]);
        K /= s.gain;
        pole_deg += s.deg;
        sec[ns++] = s;
    }
    for (int j = 0; j < v->nz; j++) zero_deg += v->zi[j] > 0.0 ? 2 : 1;
    if (zero_deg >= pole_deg) {
        inst_log(m, ST_ERROR, "logStatusError",
                 "axis %c has %d zeros and %d poles: a voltage-to-position model must be strictly proper "
                 "(fewer zeros than poles)", v->name, zero_deg, pole_deg);
        return ST_ERROR;
    }
    /* Complex zero pairs go to the free second-order section of the nearest size; when there is none,
     * two real poles are joined into one (always possible for a strictly proper model). */
    for (int j = 0; j < v->nz; j++) {
        if (!(v->zi[j] > 0.0)) continue;
        double size = hypot(v->zr[j], v->zi[j]), score = INFINITY;
        int best = -1;
        for (int k = 0; k < ns; k++) {
            if (sec[k].deg != 2 || sec[k].zdeg != 0) continue;
            double d = fabs(log1p(size) - log1p(section_size(&sec[k])));
            if (d < score) score = d, best = k;
        }
        if (best < 0) {
            int i1 = -1, i2 = -1;
            for (int k = 0; k < ns && i2 < 0; k++)
                if (sec[k].kind == 1 && sec[k].zdeg == 0) {
                    if (i1 < 0) i1 = k;
                    else i2 = k;
                }
            if (i2 < 0) {
                inst_log(m, ST_ERROR, "logStatusError", "axis %c: cannot place the complex zero pair %g +- j%g",
                         v->name, v->zr[j], v->zi[j]);
                return ST_ERROR;
            }
            sec[i1].kind = 3;
            sec[i1].p2 = sec[i2].p1;
            sec[i1].deg = 2;
            sec[i1].gain *= sec[i2].gain;
            for (int k = i2; k + 1 < ns; k++) sec[k] = sec[k + 1];
            ns--;
            best = i1;
        }
        multiply_zero(&sec[best], v->zr[j], v->zi[j]);
        K *= normalizer(v->zr[j], v->zi[j]);
    }
    /* Real zeros to the section with room whose poles are of the nearest size. */
    for (int j = 0; j < v->nz; j++) {
        if (v->zi[j] > 0.0) continue;
        double score = INFINITY;
        int best = -1;
        for (int k = 0; k < ns; k++) {
            if (sec[k].zdeg >= sec[k].deg) continue;
            double d = fabs(log1p(fabs(v->zr[j])) - log1p(section_size(&sec[k])));
            if (d < score) score = d, best = k;
        }
        multiply_zero(&sec[best], v->zr[j], 0.0); /* best >= 0: fewer zeros than poles */
        K *= normalizer(v->zr[j], 0.0);
    }

    /* The cascade: the input of each section is the output Cr x + Dr u of the ones before it. */
    int n = pole_deg, off = 0;
    double Cr[GANTRY_MAX_ORDER] = {0.0}, Dr = 1.0;
    a->n = n;
    memset(a->A, 0, sizeof a->A);
    memset(a->B, 0, sizeof a->B);
    for (int k = 0; k < ns; k++) {
        double As[4], Bs[2], Cs[2], Ds;
        int q = sec[k].deg;
        section_ss(&sec[k], As, Bs, Cs, &Ds);
        for (int i = 0; i < q; i++) {
            for (int j = 0; j < off; j++) a->A[(off + i) * n + j] = Bs[i] * Cr[j];
            for (int j = 0; j < q; j++) a->A[(off + i) * n + off + j] = As[i * q + j];
            a->B[off + i] = Bs[i] * Dr;
        }
        for (int j = 0; j < off; j++) Cr[j] *= Ds;
        for (int j = 0; j < q; j++) Cr[off + j] = Cs[j];
        Dr *= Ds;
        off += q;
    }
    if (Dr != 0.0) { /* cannot happen: some section has fewer zeros than poles */
        inst_log(m, ST_ERROR, "logStatusError", "axis %c: internal error, the cascade has a direct term", v->name);
        return ST_ERROR;
    }
    a->d = 0.0;
    for (int i = 0; i < n; i++) {
        a->C[i] = K * Cr[i];
        a->d += a->C[i] * a->B[i];
    }
    for (int j = 0; j < n; j++) {
        a->Cv[j] = 0.0;
        for (int i = 0; i < n; i++) a->Cv[j] += a->C[i] * a->A[i * n + j];
    }
    /* Stiffness with friction on: the Jacobian at the steepest friction slope k = V_c / v_s,
     * J = A - B k Cv / (1 + k d), from u_eff = u - V_c tanh((Cv x + d u_eff) / v_s). */
    a->rho = 0.0;
    if (v->friction > 0.0) {
        double J[GANTRY_MAX_ORDER * GANTRY_MAX_ORDER], k = v->friction / friction_velocity;
        double gain = k / (1.0 + k * fabs(a->d));
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) J[i * n + j] = a->A[i * n + j] - a->B[i] * gain * a->Cv[j];
        a->rho = spectral_bound(n, J);
    }
    memset(a->x, 0, sizeof a->x);
    a->h_discretized = 0.0;
    return ST_OK;
}

int model_initialize(Instance *m) {
    ModelData *p = &m->d;
    for (int i = 0; i < GANTRY_AXES; i++) {
        AxisView v = axis_view(p, i);
        int status = realize(m, &v, &p->s.axis[i], p->friction_velocity);
        if (status != ST_OK) return status;
    }
    return ST_OK;
}

void model_outputs(Instance *m) {
    ModelData *p = &m->d;
    for (int i = 0; i < GANTRY_AXES; i++) {
        AxisView v = axis_view(p, i);
        const GantryAxis *a = &p->s.axis[i];
        double y = 0.0;
        for (int k = 0; k < a->n; k++) y += a->C[k] * a->x[k];
        if (v.resolution > 0.0) y = v.resolution * round(y / v.resolution); /* encoder quantization */
        *v.position = y;
    }
}

/* The voltage that drives the axis with Coulomb friction V_c: u_eff = u - V_c tanh(v / v_s), with
 * the axis velocity v = Cv x + d u_eff.  For d != 0 (relative degree 1) this is solved for u_eff by
 * Newton's method kept inside [u - V_c, u + V_c], where the root lies. */
static double driving_voltage(const GantryAxis *a, const double *x, double u, double Vc, double vs) {
    double cv = 0.0;
    for (int k = 0; k < a->n; k++) cv += a->Cv[k] * x[k];
    if (a->d == 0.0) return u - Vc * tanh(cv / vs);
    double lo = u - Vc, hi = u + Vc, w = u - Vc * tanh((cv + a->d * u) / vs);
    for (int it = 0; it < 200; it++) {
        double t = tanh((cv + a->d * w) / vs);
        double g = w + Vc * t - u;
        if (g == 0.0) return w;
        if (g > 0.0) hi = w;
        else lo = w;
        double next = w - g / (1.0 + Vc * a->d / vs * (1.0 - t * t));
        if (!(next > lo && next < hi)) next = 0.5 * (lo + hi);
        if (fabs(next - w) <= 1e-15 * (fabs(w) + Vc)) return next;
        w = next;
    }
    return w;
}

static void derivative(const GantryAxis *a, const double *x, double u, double Vc, double vs, double *dx) {
    double w = driving_voltage(a, x, u, Vc, vs);
    for (int i = 0; i < a->n; i++) {
        double s = a->B[i] * w;
        for (int k = 0; k < a->n; k++) s += a->A[i * a->n + k] * x[k];
        dx[i] = s;
    }
}

static void rk4(GantryAxis *a, double u, double Vc, double vs, double h, long count) {
    int n = a->n;
    double dt = h / count, k1[GANTRY_MAX_ORDER], k2[GANTRY_MAX_ORDER], k3[GANTRY_MAX_ORDER],
           k4[GANTRY_MAX_ORDER], xt[GANTRY_MAX_ORDER];
    for (long j = 0; j < count; j++) {
        derivative(a, a->x, u, Vc, vs, k1);
        for (int i = 0; i < n; i++) xt[i] = a->x[i] + 0.5 * dt * k1[i];
        derivative(a, xt, u, Vc, vs, k2);
        for (int i = 0; i < n; i++) xt[i] = a->x[i] + 0.5 * dt * k2[i];
        derivative(a, xt, u, Vc, vs, k3);
        for (int i = 0; i < n; i++) xt[i] = a->x[i] + dt * k3[i];
        derivative(a, xt, u, Vc, vs, k4);
        for (int i = 0; i < n; i++) a->x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

int model_step(Instance *m, double h) {
    ModelData *p = &m->d;
    for (int i = 0; i < GANTRY_AXES; i++) {
        AxisView v = axis_view(p, i);
        GantryAxis *a = &p->s.axis[i];
        int n = a->n;
        if (v.friction > 0.0) {
            /* Not linear any more: RK4 substeps, at least rk4_substeps and enough that h_sub rho <= 0.1. */
            double need = ceil(h * a->rho / 0.1);
            long count = p->rk4_substeps;
            if (need > count) count = need < 1e9 ? (long)need : 1000000000L;
            rk4(a, v.u, v.friction, p->friction_velocity, h, count);
            continue;
        }
        if (h != a->h_discretized) {
            if (zoh_discretize(n, 1, a->A, a->B, h, a->Ad, a->Bd)) {
                inst_log(m, ST_ERROR, "logStatusError", "cannot discretize axis %c (order %d)", v.name, n);
                return ST_ERROR;
            }
            a->h_discretized = h;
        }
        double x[GANTRY_MAX_ORDER];
        for (int r = 0; r < n; r++) {
            x[r] = a->Bd[r] * v.u;
            for (int k = 0; k < n; k++) x[r] += a->Ad[r * n + k] * a->x[k];
        }
        memcpy(a->x, x, sizeof(double) * n);
    }
    return ST_OK;
}
