"""Fast norm-optimal ILC (Ratcliffe et al.): the Riccati form of NOILC, acting inside the trial."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from ..fmu import native
from ..errors import RecipeError
from .protocol import Problem, initial_input, per_channel
from .registry import register


class _Channel:
    """Offline matrices (eqs. 2, 5-10) and the observer of one channel's nominal model."""

    def __init__(self, model, n: int, q: float, r: float, obs_q: float, obs_r: float):
        A, B, C = model.A, model.B[:, None], model.C[None, :]
        if model.D != 0:
            raise RecipeError("[learner] fnoilc: the nominal model must be strictly proper (D = 0)")
        self.A, self.B, self.C = A, B, C
        nx = A.shape[0]
        self.omega = (B.T / r).ravel()                 # (10)
        self._lib = native.library()                   # None: the numpy fallbacks below
        if self._lib is not None:
            self.beta, self.gamma, self.lam = native.fnoilc_riccati(self._lib, A, B, C, q, r, n)
        else:
            self.beta, self.gamma, self.lam = riccati_pass(A, B, C, q, r, n)
        # a stationary Kalman predictor: x+ = A x + B u + Lo (y - C x)
        from scipy.linalg import solve_discrete_are   # here, not at import: runs of other learners skip it

        P = solve_discrete_are(A.T, C.T, obs_q * B @ B.T + 1e-12 * np.eye(nx), np.array([[obs_r]]))
        self.Lo = (A @ P @ C.T / (C @ P @ C.T + obs_r)).ravel()
        self.x_prev = np.zeros((n, nx))                # x_k(t), the estimate of the previous trial
        self.xi = np.zeros((n, nx))

    def predictive(self, e: np.ndarray) -> None:
        """xi_{k+1}(t) = beta(t) xi_{k+1}(t+1) + gamma(t) e_k(t+1), backwards from xi(T) = 0 (8)."""
        if self._lib is not None:
            native.fnoilc_xi(self._lib, self.beta, self.gamma, e, self.xi)
        else:
            xi_recursion(self.beta, self.gamma, e, self.xi)


def riccati_pass(A, B, C, q: float, r: float, n: int):
    """F-NOILC's offline pass (2), (5)-(9) for one input and one output, in O(n nx^2) memory.

    Only K(t) is sequential (with M = [A B], one product K M and one M'(K M) per sample give
    A'KA, A'KB, B'KA and s = B'KB + R at once); alpha, beta, gamma and lambda then follow for all t in
    batched array operations, with alpha = (I + K B B'/R)^-1 = I - K B B' / s (Sherman-Morrison).
    Returns beta (n, nx, nx), gamma (n, nx), lambda (n, nx).  cosim/fmu/_native/stepper.c does the same in C.
    """
    nx = A.shape[0]
    b, c = np.ravel(B), np.ravel(C)
    M = np.hstack([A, b[:, None]])
    qCC = q * np.outer(c, c)
    Ks = np.empty((n, nx, nx))                     # K(t), later overwritten by beta(t)
    K = np.zeros((nx, nx))                         # K(T) = 0, T = n - 1
    Ks[n - 1] = K
    for t in range(n - 2, -1, -1):
        MKM = M.T @ (K @ M)
        K = MKM[:nx, :nx] + qCC - np.outer(MKM[:nx, nx], MKM[nx, :nx]) / (MKM[nx, nx] + r)   # (2)
        Ks[t] = K
    KB = Ks @ b                                    # (n, nx)
    s = KB @ b + r                                 # B'K(t)B + R
    lam = (np.einsum("i,tij->tj", b, Ks) @ A) / s[:, None]                                      # (9)
    w = KB / s[:, None]                            # alpha(t) = I - w(t) B'
    gamma = q * (c[None, :] - w * (b @ c))                                                      # (7)
    beta = Ks
    np.subtract(A.T[None], w[:, :, None] * (A @ b)[None, None, :], out=beta)                    # (6)
    return beta, gamma, lam


def xi_recursion(beta: np.ndarray, gamma: np.ndarray, e: np.ndarray, xi: np.ndarray) -> None:
    """xi(t) = beta(t) xi(t+1) + gamma(t) e(t+1) backwards from xi(n-1) = 0, into ``xi`` (the numpy
    fallback of cosim/fmu/_native/stepper.c: a loop of one small product per sample)."""
    n = len(e)
    g = gamma[:-1] * np.asarray(e, float)[1:, None]
    xi[n - 1] = 0.0
    for t in range(n - 2, -1, -1):
        np.add(beta[t] @ xi[t + 1], g[t], out=xi[t])


class _Policy:
    """The in-trial input update (11) with the observer's state estimate.

    Sample by sample from Python through :meth:`input` and :meth:`observe`, or, being linear
    time-varying, as a whole in compiled code: :meth:`native_plan` describes it for the native
    trial loop (cosim.fmu.native, used by FmuPlant.run_trial) and :meth:`replay` reruns it over recorded
    outputs the same way.  The two agree to rounding, not bit for bit (numpy's BLAS sums its dot
    products in another order), so a run and its --resume must take the same path: both use the
    native one whenever the library is there."""

    def __init__(self, channels: list[_Channel], u_prev: np.ndarray, first: bool):
        self.channels, self.u_prev, self.first = channels, u_prev, first
        n, c = u_prev.shape
        self.x_hat = [np.zeros(ch.A.shape[0]) for ch in channels]
        self.x_trial = [np.zeros((n, ch.A.shape[0])) for ch in channels]
        self.u = u_prev.copy()
        self._started = False

    def native_plan(self, offset: np.ndarray | None = None):
        """This policy for the native trial loop (``offset`` added to the applied input), or None where
        the native library is unavailable or the policy has already begun sample by sample."""
        lib = native.library()
        if lib is None or self._started:
            return None
        self.u_prev = np.ascontiguousarray(self.u_prev, dtype=float)
        self.x_hat = [np.ascontiguousarray(x, dtype=float) for x in self.x_hat]
        flat = np.ravel
        channels = [dict(A=np.ascontiguousarray(ch.A, float), B=np.ascontiguousarray(flat(ch.B), float),
                         C=np.ascontiguousarray(flat(ch.C), float), Lo=np.ascontiguousarray(ch.Lo, float),
                         omega=np.ascontiguousarray(ch.omega, float), lam=np.ascontiguousarray(ch.lam, float),
                         xi=np.ascontiguousarray(ch.xi, float), x_prev=np.ascontiguousarray(ch.x_prev, float),
                         x_trial=self.x_trial[c], x_hat=self.x_hat[c]) for c, ch in enumerate(self.channels)]
        return native.FnoilcPlan(lib, channels, self.u_prev, self.u, self.first, offset)

    def replay(self, measured: np.ndarray) -> None:
        """Run the whole trial again over its recorded measured outputs (N, >= channels), the way the
        trial itself ran: natively when the library is there, else sample by sample."""
        plan = self.native_plan()
        if plan is not None:
            self._started = True
            plan.replay(measured)
            return
        for t in range(len(measured)):
            self.input(t)
            self.observe(t, measured[t])

    def input(self, t: int) -> np.ndarray:
        self._started = True
        n = len(self.u)
        for c, ch in enumerate(self.channels):
            self.x_trial[c][t] = self.x_hat[c]
            if not self.first and t < n - 1:
                self.u[t, c] = (self.u_prev[t, c] - ch.lam[t] @ (self.x_hat[c] - ch.x_prev[t])
                                + ch.omega @ ch.xi[t])
        return self.u[t]

    def observe(self, t: int, y: np.ndarray) -> None:
        for c, ch in enumerate(self.channels):
            x = self.x_hat[c]
            self.x_hat[c] = ch.A @ x + ch.B.ravel() * self.u[t, c] + ch.Lo * (y[c] - ch.C.ravel() @ x)


@register
class FastNormOptimal:
    """Fast norm-optimal ILC (F-NOILC), Ratcliffe et al. eqs. (2)-(11), per channel.

    Offline, backwards from K(T) = 0 (T = N-1, the last sample) on the nominal model (A, B, C)::

        K(t) = A'K(t+1)A + C'QC - A'K(t+1)B (B'K(t+1)B + R)^-1 B'K(t+1)A          (2)
        alpha = (I + K B R^-1 B')^-1, beta = alpha A', gamma = alpha C'Q,
        lambda = (B'K B + R)^-1 B'K A, omega = R^-1 B'                              (5)-(10)

    between trials, backwards from xi(T) = 0: xi_{k+1}(t) = beta(t) xi_{k+1}(t+1) + gamma(t) e_k(t+1) (8),
    and inside trial k+1, at every sample t < T, with x the state estimate of a Luenberger (stationary
    Kalman) predictor of the nominal model driven by the applied input and the measured output::

        u_{k+1}(t) = u_k(t) - lambda(t) (x_{k+1}(t) - x_k(t)) + omega(t) xi_{k+1}(t)          (11)

    Index convention: e_k(t+1) drives xi(t), so u(t) answers to the errors after it; u(N-1) never
    reaches the output within the trial and keeps its value.  Trial 0 runs u_0 (zero) open loop and
    only records its state estimate.

    Convergence: the same as lifted NOILC (``noilc``, q = Q, r = R), of which it is the causal
    implementation: with an exact model and no noise the two give the same inputs, and the error
    norm is non-increasing for any Q, R > 0.  Table I: Q = 100 (X, Y), 1000 (Z), R = 0.01.
    """

    name: typing.ClassVar[str] = "fnoilc"

    @dataclass(frozen=True)
    class Params:
        q: float | tuple[float, ...] = field(default=1.0, metadata={"doc": "Q, weight on the error", "gt": 0.0})
        r: float | tuple[float, ...] = field(default=0.01, metadata={"doc": "R, weight on the input change",
                                                                      "gt": 0.0})
        observer_q: float = field(default=1.0, metadata={"doc": "observer design: input noise intensity", "gt": 0.0})
        observer_r: float = field(default=1e-12, metadata={"doc": "observer design: measurement noise variance",
                                                           "gt": 0.0})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})

    def __init__(self, problem: Problem, params: Params):
        self.problem, self.params = problem, params
        from ..budget import check_memory

        model = problem.require_model(self.name)
        c, n = problem.n_channels, problem.n_samples
        nx = max((m.order for m in model.channels), default=0)
        # per channel: K/beta (N x nx x nx), gamma, lambda, the state estimates and xi (N x nx each)
        check_memory(8.0 * c * n * (2 * nx * nx + 6 * nx), f"the fnoilc learner on N = {n} samples x {c} channel(s) "
                     f"with a model of order {nx}", "[learner]")
        q, r = per_channel(params.q, c, "[learner] q"), per_channel(params.r, c, "[learner] r")
        import warnings

        try:
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # the failure below says it in one line
                self.channels = [_Channel(model[i], n, q[i], r[i], params.observer_q, params.observer_r)
                                 for i in range(c)]
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise RecipeError(f"[learner] {self.name}: the Riccati or observer design on the nominal model failed "
                              f"({str(exc).split('.')[0]}): check the [model] (stable, of sensible gain) and q, r, "
                              "observer_q, observer_r") from None
        for i, ch in enumerate(self.channels):
            if not all(np.isfinite(x).all() for x in (ch.beta, ch.gamma, ch.lam, ch.Lo)):
                raise RecipeError(f"[learner] {self.name}: channel {i}: the Riccati or observer gains are not finite: "
                                  "check the [model] (stable, of sensible gain) and q, r, observer_q, observer_r")
        self._policy: _Policy | None = None

    def initial_input(self) -> np.ndarray:
        return initial_input(self.problem, self.params.u0)

    def in_trial(self, k: int, u: np.ndarray) -> _Policy:
        """The policy that computes trial k's input sample by sample (trial 0: u_0 as it is)."""
        self._policy = _Policy(self.channels, u, first=(k == 0))
        return self._policy

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        """After trial k: keep its state estimates as x_k and compute xi_{k+1}; returns u_k, which the
        next trial corrects sample by sample."""
        if self._policy is None:
            raise RuntimeError("fnoilc.update before a trial ran with its in-trial policy")
        for c, ch in enumerate(self.channels):
            ch.x_prev = self._policy.x_trial[c]
            ch.predictive(e[:, c])
        return u.copy()

    def state(self) -> dict:
        """Per channel, the previous trial's state estimates x_k and the predictive term xi_{k+1}."""
        out = {}
        for c, ch in enumerate(self.channels):
            out[f"x_prev[{c}]"], out[f"xi[{c}]"] = np.array(ch.x_prev), np.array(ch.xi)
        return out

    def restore(self, state: dict) -> None:
        for c, ch in enumerate(self.channels):
            ch.x_prev, ch.xi = np.array(state[f"x_prev[{c}]"], float), np.array(state[f"xi[{c}]"], float)

    def lifted_equivalent(self):
        from .quadratic import NormOptimal

        p = self.params
        if getattr(self, "_lifted", None) is None:    # built once (dense N x N per channel), for every analysis of it
            self._lifted = NormOptimal(self.problem, NormOptimal.Params(q=p.q, r=p.r, u0=p.u0))
        return self._lifted
