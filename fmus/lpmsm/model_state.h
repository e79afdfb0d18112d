/* What lpmsm keeps between samples besides its variables. */
#ifndef LPMSM_STATE_H
#define LPMSM_STATE_H
typedef struct {
    double x, v, i;          /* carriage position (m), velocity (m/s), motor current (A) */
    double xm[4];            /* reference model: r_m and its first three derivatives */
    double Adm[16], Bdm[4];  /* reference model, zero-order hold over one sample Ts */
    double Adh[16], Bdh[4];  /* the same over Ts/2: the feedforward looks at the middle of the sample */
    double I;                /* integral term of the PID (A) */
    double D;                /* filtered derivative term of the PID (A) */
    double e_prev;           /* control error of the previous sample (m) */
    double i_max;            /* current command limit F_max / K_f (A) */
} ModelState;
#endif
