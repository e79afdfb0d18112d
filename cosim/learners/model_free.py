"""Model-free gradient ILC (Huo, Freeman & Liu): the gradient from two extra experiments, no model."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from .operators import q_filter, q_response
from .protocol import Problem, initial_input, optional_state, per_channel
from .registry import register

#: What each of an iteration's three trials is (trial k is ``ROLES[k % 3]``).
ROLES = ("current", "mean", "perturbed")


@register
class ModelFree:
    """Model-free gradient ILC, after Huo, Freeman & Liu, "Model-free gradient iterative learning
    control for non-linear systems".

    Each iteration j runs three experiments, each a trial of the run (trials 3j, 3j + 1, 3j + 2)::

        trial 3j      u_j                       -> e_j         (the current input)
        trial 3j + 1  ubar_j = mean_t u_j(t)    -> e_bar       (per channel, constant in time)
        trial 3j + 2  ubar_j + alpha P e_j      -> e_alpha     (P reverses time: (P x)(t) = x(N-1-t))

        g_j     = P (e_bar - e_alpha) / alpha                  (the gradient estimate)
        u_{j+1} = Q(q) ( u_j + beta g_j )

    with e = r - y, alpha the ``perturbation``, beta the ``step_size`` and Q = 1 or the zero-phase
    Butterworth of the other learners.  No model is needed.

    Where it is exact: on an LTI plant (the trial starting at rest) y(p) = y_0 + T p with T the
    lower-triangular Toeplitz matrix of its Markov parameters, so e_bar - e_alpha = alpha T P e_j and,
    since P T P = T' for a Toeplitz T, g_j = T' e_j: the gradient of ||e||^2 / 2 at u_j, for any
    alpha, to rounding — the update is gradient ILC u_{j+1} = u_j + beta T' e_j.  On a nonlinear
    plant g_j is T(ubar)' e_j to O(alpha), with T(ubar) the plant linearised along the trial of the
    constant input ubar_j, not along u_j: an approximation whose error grows with the plant's
    nonlinearity over the range u_j sweeps and with alpha.

    Convergence (LTI, Q = 1): e_{j+1} = (I - beta T T') e_j, monotone in the 2-norm for
    0 < beta < 2 / sigma_max(T)^2 (|1 - beta |T(e^{iw})|^2| < 1 in frequency), to the projection of
    e_0 on T's left null space (zero for a T with a non-zero first Markov parameter; with a delay d,
    the first d errors, which no input reaches).  Slow where |T(e^{iw})| is small.

    Every experiment is a trial: it is numbered, written to Parquet, logged and counted in --trials
    (30 trials are 10 iterations); metrics carry ``is_current_input`` (true for trials 3j) so
    convergence is read over those.
    """

    name: typing.ClassVar[str] = "model_free"

    @dataclass(frozen=True)
    class Params:
        step_size: float | tuple[float, ...] = field(default=1.0, metadata={
            "doc": "beta, the gradient step (LTI: monotone for 0 < beta < 2 / sigma_max(T)^2)", "gt": 0.0})
        perturbation: float | tuple[float, ...] = field(default=0.1, metadata={
            "doc": "alpha, the size of the time-reversed error added to the mean input in the third experiment",
            "gt": 0.0})
        q_cutoff: float | None = field(default=None, metadata={
            "doc": "cut-off of Qbar as a fraction of Nyquist; absent: Q = 1", "gt": 0.0, "lt": 1.0})
        q_order: int = field(default=2, metadata={"doc": "order of the Butterworth Qbar", "ge": 1, "le": 12})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})

    def __init__(self, problem: Problem, params: Params):
        self.problem, self.params = problem, params
        c = problem.n_channels
        self.beta = np.array(per_channel(params.step_size, c, "[learner] step_size"), dtype=float)
        self.alpha = np.array(per_channel(params.perturbation, c, "[learner] perturbation"), dtype=float)
        self._u = self._e = self._mean = self._e_mean = None
        self.gradient: np.ndarray | None = None   # g_j of the last completed iteration

    def initial_input(self) -> np.ndarray:
        return initial_input(self.problem, self.params.u0)

    def trial_role(self, k: int) -> str:
        """What trial k is: ``"current"`` (u_j), ``"mean"`` or ``"perturbed"``."""
        return ROLES[k % 3]

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        """The input of trial k + 1, after trial k (of role ``trial_role(k)``) gave the error ``e``."""
        role = self.trial_role(k)
        if role == "current":
            self._u, self._e = np.array(u, dtype=float), np.array(e, dtype=float)
            self._mean = np.broadcast_to(np.mean(self._u, axis=0), self._u.shape).copy()
            return self._mean.copy()
        if self._u is None:
            raise RuntimeError(f"model_free.update after a '{role}' trial {k} without its iteration's current trial")
        if role == "mean":
            self._e_mean = np.array(e, dtype=float)
            return self._mean + self.alpha * self._e[::-1]
        self.gradient = (self._e_mean - np.asarray(e, dtype=float))[::-1] / self.alpha
        return q_filter(self._u + self.beta * self.gradient, self.params.q_cutoff, self.params.q_order)

    def state(self) -> dict:
        """The iteration's current input and error, its mean input, the mean trial's error and the last gradient."""
        return optional_state(u=self._u, e=self._e, mean=self._mean, e_mean=self._e_mean, gradient=self.gradient)

    def restore(self, state: dict) -> None:
        def get(key):
            return np.array(state[key], dtype=float) if key in state else None

        self._u, self._e, self._mean, self._e_mean, self.gradient = (get(k) for k in ("u", "e", "mean", "e_mean",
                                                                                      "gradient"))

    def analysis_equivalent(self, T_markov: np.ndarray, T_freq=None):
        """What ``cosim analyze`` studies in its place: the gradient step u + beta T'e on the system whose
        Markov parameters are ``T_markov`` (what the three experiments estimate there, exactly if LTI)."""
        return _GradientStep(self, np.asarray(T_markov, float), T_freq), (
            "model_free needs no model to run; analysed as the gradient step Q (u + beta T'e) it estimates, exactly "
            "on an LTI plant, with T this system's lifted operator (one iteration = three trials)")


class _GradientStep:
    """u_{j+1} = Q (u_j + beta T' e_j) for analysis, T the lower-triangular Toeplitz of ``g``."""

    def __init__(self, learner: ModelFree, g: np.ndarray, T_freq):
        self.learner, self.g, self.T_freq = learner, g, T_freq
        self.params = learner.params

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        # T'e by numpy's FFT (cosim.lifted): scipy.signal's import alone costs more than a model_free run
        from ..lifted import LowerToeplitz

        T = LowerToeplitz(self.g)
        grad = np.column_stack([T.rmatvec(e[:, c]) for c in range(e.shape[1])])
        p = self.params
        return q_filter(u + self.learner.beta * grad, p.q_cutoff, p.q_order)

    def linear_maps(self, ch: int) -> tuple[np.ndarray, np.ndarray]:
        from scipy.linalg import toeplitz

        n = len(self.g)
        Qm = q_filter(np.eye(n), self.params.q_cutoff, self.params.q_order)
        return Qm, self.learner.beta[ch] * Qm @ toeplitz(self.g, np.zeros(n)).T

    def frequency_response(self, ch: int, w: np.ndarray):
        """Q(e^{iw}) and L(e^{iw}) = beta conj(T(e^{iw})) (the adjoint)."""
        Q = q_response(self.params.q_cutoff, self.params.q_order, w)
        if self.T_freq is None:
            T = np.exp(-1j * np.outer(w, np.arange(len(self.g)))) @ self.g
        else:
            T = self.T_freq
        return Q, self.learner.beta[ch] * np.conj(T)
