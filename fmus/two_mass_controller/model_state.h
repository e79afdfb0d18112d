/* What two_mass_controller keeps between samples besides its variables. */
#ifndef TWO_MASS_CONTROLLER_STATE_H
#define TWO_MASS_CONTROLLER_STATE_H
typedef struct {
    double e_prev;        /* control error of the previous sample */
    double D;             /* filtered derivative term of the previous sample */
} ModelState;
#endif
