"""Optimization-based ILC: Norrlöf & Gunnarsson's Algorithm 3, and lifted norm-optimal ILC."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from .. import status
from ..errors import RecipeError


def cho_factor(a):
    """scipy.linalg's Cholesky factor, imported on first use (0.2 s a run of another learner skips)."""
    from scipy.linalg import cho_factor as factor

    return factor(a)


def cho_solve(factor, b):
    from scipy.linalg import cho_solve as solve

    return solve(factor, b)
from .protocol import Problem, Stateless, initial_input, per_channel
from .registry import register


class _LiftedQuadratic(Stateless):
    """Shared machinery: per channel, u_{k+1} = (W_u + lam I + T'W_e T)^-1 ((lam I + T'W_e T) u_k + T'W_e e_k).

    The N x N matrices are formed (Algorithm 3 is defined by them) and factored once by Cholesky.
    """

    @status.timed(lambda self, problem, *_: f"forming and factoring the {self.name} learner's lifted maps "
                                            f"(N = {problem.n_samples})")
    def _setup(self, problem: Problem, w_e, w_u, lam):
        from ..budget import check_memory

        model = problem.require_model(self.name)
        n, c = problem.n_samples, problem.n_channels
        # the lifted form holds N x N matrices per channel (T, T'T and its Cholesky factor, and a temporary)
        check_memory(4.0 * c * n * n * 8, f"the lifted '{self.name}' learner on N = {n} samples x {c} channel(s) "
                     "(dense N x N matrices; fnoilc is the O(N) form of noilc)", "[learner]")
        self.w_e, self.w_u, self.lam = (per_channel(x, c, f"[learner] {k}") for k, x in
                                        (("w_e", w_e), ("w_u", w_u), ("lam", lam)))
        self.T, self.factor = [], []
        for ch in range(c):
            with np.errstate(over="ignore", invalid="ignore"):
                T = model[ch].toeplitz(n)
                TtT = self.w_e[ch] * T.T @ T
            if not np.isfinite(TtT).all():
                raise RecipeError(f"[learner] {self.name}: channel {ch}: the nominal model's impulse response over "
                                  f"{n} samples overflows (an unstable [model]?): expected finite lifted matrices")
            self.T.append(T)
            try:
                self.factor.append(cho_factor((self.w_u[ch] + self.lam[ch]) * np.eye(n) + TtT))
            except np.linalg.LinAlgError:
                raise RecipeError(f"[learner] {self.name}: channel {ch}: W_u + lam I + T'W_e T is not positive definite "
                                  "to rounding (the nominal model's gains are far apart, or rho = lam = 0 with a delay): "
                                  "raise rho or lam, or check the [model]") from None

    def initial_input(self) -> np.ndarray:
        return initial_input(self.problem, self.params.u0)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        nxt = np.empty_like(u)
        for ch in range(u.shape[1]):
            T = self.T[ch]
            rhs = self.lam[ch] * u[:, ch] + self.w_e[ch] * (T.T @ (T @ u[:, ch])) + self.w_e[ch] * (T.T @ e[:, ch])
            nxt[:, ch] = cho_solve(self.factor[ch], rhs)
        return nxt

    def linear_maps(self, ch: int) -> tuple[np.ndarray, np.ndarray]:
        """A_u and A_e of ``u_{k+1} = A_u u_k + A_e e_k`` for channel ``ch`` (dense, N x N).

        The same factor and products as :meth:`update`, applied to all N unit vectors at once (one
        matrix solve instead of 2N vector solves), so :func:`cosim.analysis.linear_maps` gets the
        operator of the code that runs in O(N^3) BLAS time rather than 2N separate updates.

        Returns
        -------
        A_u, A_e : numpy.ndarray
            N x N matrices with ``update(u, e)[:, ch] == A_u @ u[:, ch] + A_e @ e[:, ch]``.
        """
        T, n = self.T[ch], self.T[ch].shape[0]
        A_u = cho_solve(self.factor[ch], self.lam[ch] * np.eye(n) + self.w_e[ch] * (T.T @ T))
        A_e = cho_solve(self.factor[ch], self.w_e[ch] * T.T)
        return A_u, A_e

    def lifted_operators(self, ch: int) -> tuple[np.ndarray, np.ndarray]:
        """The matrices Q and L of eqs. (18)-(19) for channel ``ch`` (dense, N x N)."""
        T, n = self.T[ch], self.T[ch].shape[0]
        inner = self.lam[ch] * np.eye(n) + self.w_e[ch] * T.T @ T
        Q = cho_solve(self.factor[ch], inner)
        L = np.linalg.solve(inner, self.w_e[ch] * T.T)
        return Q, L


@register
class Quadratic(_LiftedQuadratic):
    """Quadratic-criterion ILC, Algorithm 3 of Norrlöf & Gunnarsson (2002), eqs. (17)-(19).

    With W_e = w_e I, W_u = rho I and the lifted nominal model T (lower-triangular Toeplitz of its
    Markov parameters), per channel::

        Q = (W_u + lam I + T' W_e T)^-1 (lam I + T' W_e T)                  (18)
        L = (lam I + T' W_e T)^-1 T' W_e                                     (19)
        u_{k+1} = Q (u_k + L e_k)

    Index convention: lifted over the whole trial, samples 0..N-1 of u and e (e(0) gets no weight
    when the model has a delay, since T's first row is then zero).

    Convergence: with an exact model Q(I - L T) = (W_u + lam I + T'W_eT)^-1 lam I, whose singular
    values lam / (rho + lam + w_e s_i^2) < 1: monotone for any lam >= 0 and rho > 0 (or lam > 0);
    rho > 0 trades the asymptotic error for robustness.  The paper's designs 3a/3b: rho = 0.01 / 0.1,
    lam = 0.1, w_e = 1.
    """

    name: typing.ClassVar[str] = "quadratic"

    @dataclass(frozen=True)
    class Params:
        rho: float | tuple[float, ...] = field(default=0.01, metadata={"doc": "W_u = rho I", "ge": 0.0})
        lam: float | tuple[float, ...] = field(default=0.1, metadata={"doc": "lambda, the weight on u_{k+1} - u_k",
                                                                       "ge": 0.0})
        w_e: float | tuple[float, ...] = field(default=1.0, metadata={"doc": "W_e = w_e I", "gt": 0.0})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})

    def __init__(self, problem: Problem, params: Params):
        self.problem, self.params = problem, params
        self._setup(problem, params.w_e, params.rho, params.lam)


@register
class NormOptimal(_LiftedQuadratic):
    """Norm-optimal ILC (Amann, Owens, Rogers) in lifted form — the reference for ``fnoilc``.

    Each update minimises, on the nominal model T, per channel::

        J(u_{k+1}) = q ||e_{k+1}||^2 + r ||u_{k+1} - u_k||^2
        =>  u_{k+1} = u_k + (r I + q T'T)^-1 q T' e_k

    i.e. Algorithm 3 with rho = 0, lam = r, w_e = q.  Index convention as ``quadratic``: the whole
    trial at once; u(N-1) never moves the output within the trial and so is never changed.

    Convergence: monotone in the error norm for any q, r > 0 with an exact model
    (||e_{k+1}|| <= ||e_k||); with model error, monotone if the multiplicative error keeps
    Re(1 + Delta) > 0 weighted as in Amann et al.  Ratcliffe et al.'s Table I: q = 100 (X, Y),
    1000 (Z), r = 0.01.

    ``u_min``/``u_max`` clip the updated plant input (r + u_{k+1} or u_{k+1}) to an actuator's range
    after each update, as a user would by hand: the clipped law is no longer the minimiser of J and
    the guarantees above are lost; ``constrained`` solves the bounded problem instead.
    """

    name: typing.ClassVar[str] = "noilc"

    @dataclass(frozen=True)
    class Params:
        q: float | tuple[float, ...] = field(default=1.0, metadata={"doc": "weight on the error", "gt": 0.0})
        r: float | tuple[float, ...] = field(default=0.01, metadata={"doc": "weight on the input change", "gt": 0.0})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})
        u_min: float | tuple[float, ...] | None = field(default=None, metadata={
            "unit": "input unit", "doc": "clip the updated plant input to at least this (by hand: voids the "
            "convergence guarantee, see constrained); absent: no clipping", "allow_inf": True})
        u_max: float | tuple[float, ...] | None = field(default=None, metadata={
            "unit": "input unit", "doc": "clip the updated plant input to at most this; absent: no clipping",
            "allow_inf": True})

    def __init__(self, problem: Problem, params: Params):
        self.problem, self.params = problem, params
        self._setup(problem, params.q, 0.0, params.r)
        c = problem.n_channels
        self.clip = None
        if params.u_min is not None or params.u_max is not None:
            lo = [-np.inf if v is None else v for v in per_channel(params.u_min, c, "[learner] u_min")]
            hi = [np.inf if v is None else v for v in per_channel(params.u_max, c, "[learner] u_max")]
            for ch in range(c):
                if not lo[ch] <= hi[ch]:
                    raise RecipeError(f"[learner] {self.name}: u_min = {lo[ch]:g} > u_max = {hi[ch]:g} (channel {ch}): "
                                      "expected u_min <= u_max")
            offset = problem.reference if problem.ilc_enters == "reference" else np.zeros_like(problem.reference)
            self.clip = (np.array(lo) - offset, np.array(hi) - offset)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        nxt = np.empty_like(u)
        for ch in range(u.shape[1]):
            nxt[:, ch] = u[:, ch] + cho_solve(self.factor[ch], self.w_e[ch] * (self.T[ch].T @ e[:, ch]))
        return nxt if self.clip is None else np.clip(nxt, *self.clip)

    def linear_maps(self, ch: int) -> tuple[np.ndarray, np.ndarray]:
        """A_u = I and A_e = (r I + q T'T)^-1 q T' of :meth:`update`, formed in one solve (see
        :meth:`_LiftedQuadratic.linear_maps`)."""
        T, n = self.T[ch], self.T[ch].shape[0]
        return np.eye(n), cho_solve(self.factor[ch], self.w_e[ch] * T.T)
