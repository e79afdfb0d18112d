/* What lti keeps between steps besides its variables: an observer-canonical realization. */
#ifndef LTI_STATE_H
#define LTI_STATE_H
#define LTI_MAX_ORDER 10
typedef struct {
    int n;
    double x[LTI_MAX_ORDER];
    double A[LTI_MAX_ORDER * LTI_MAX_ORDER], B[LTI_MAX_ORDER], D; /* C = [1 0 ... 0] */
    double Ad[LTI_MAX_ORDER * LTI_MAX_ORDER], Bd[LTI_MAX_ORDER];  /* per step: A, B or their ZOH */
    double h_discretized;                                         /* step of Ad, Bd (continuous) */
} ModelState;
#endif
