"""Independent models the tests hold the FMUs and learners to, built here from the papers'
equations with python-control — never from cosim's own code."""

import control as ct
import numpy as np

# two_mass: plants.md defaults, written out (not read from the FMU or cosim.models)
J_m, J_a, k, d, f_m, k_u, r_g = 0.05, 0.1, 500.0, 0.5, 0.1, 1.0, 1.0
K_p, K_d, T_f, Ts = 60.0, 4.1, 0.002, 0.001


def two_mass_A(stiffness: float = k) -> np.ndarray:
    """State matrix of eqs. (34) of Wallén et al., x = (y, y', z, z')."""
    return np.array([
        [0, 1, 0, 0],
        [-r_g**2 * stiffness / J_m, -(f_m + r_g**2 * d) / J_m, r_g * stiffness / J_m, r_g * d / J_m],
        [0, 0, 0, 1],
        [r_g * stiffness / J_a, r_g * d / J_a, -stiffness / J_a, -d / J_a],
    ])


def controller_F():
    """F(z) = K_p + K_d (1 - z^-1) / ((T_f + Ts) - T_f z^-1), on e = r - y."""
    return ct.tf([K_p * (T_f + Ts) + K_d, -K_p * T_f - K_d], [T_f + Ts, -T_f], Ts)


def two_mass_closed_loop(with_acceleration: bool = False):
    """r -> (y, z[, z'']) of the joint under F, discrete, by python-control's feedback."""
    A = two_mass_A()
    B = np.array([[0], [k_u / J_m], [0], [0]])
    rows = [[1, 0, 0, 0], [0, 0, 1, 0]] + ([A[3]] if with_acceleration else [])
    C = np.array(rows, dtype=float)
    plant = ct.c2d(ct.ss(A, B, C, np.zeros((len(rows), 1))), Ts, "zoh")
    selector = np.zeros((1, len(rows)))
    selector[0, 0] = 1.0
    return ct.feedback(plant * ct.ss(controller_F()), selector)


def T_yz(stiffness: float = k):
    """z = T_yz(s) y from eqs. (34): r_g (d s + k) / (J_a s^2 + d s + k)."""
    return ct.tf([r_g * d, r_g * stiffness], [J_a, d, stiffness])
