"""Jacobian ILC: gradient and Gauss-Newton updates on a model that offers H v and H' w.

The model is a linear :class:`cosim.models.NominalModel` (H = T, block diagonal, the same at every
input) or an FMU (:class:`cosim.fmu_model.FmuModel`, ``[model] kind = "fmu"``: H is the Jacobian of
the model FMU's trial map, re-taken every ``relinearize`` trials).  Neither learner looks inside the
model: they call ``linearize(u)``, ``jvp(v)`` (H v) and ``vjp(w)`` (H' w) only.  Signals are
(N, channels); every channel is learned at once (an FMU model couples them).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from ..errors import RecipeError
from .protocol import Problem, initial_input, optional_state
from .registry import register


def _model(problem: Problem, name: str):
    model = problem.require_model(name, jacobian=True)
    if model.n_channels != problem.n_channels:
        raise RecipeError(f"[learner] {name}: the model has {model.n_channels} channel(s) but the trial "
                          f"{problem.n_channels}")
    return model


class _Relinearized:
    """Re-takes the model's linearization at u_k when ``relinearize`` trials have passed since the last."""

    def _linearize(self, k: int, u: np.ndarray) -> None:
        if self._last is None or k - self._last >= self.params.relinearize:
            self.model.linearize(u)
            self._last = k
            self._linearized_at = np.array(u, dtype=float)

    def initial_input(self) -> np.ndarray:
        return initial_input(self.problem, self.params.u0)

    def state(self) -> dict:
        """Where and at which trial the model was last linearized (an FMU model's Jacobian is taken
        there again on :meth:`restore`), and the CG iterations of each update."""
        return optional_state(linearized_trial=self._last, linearized_at=getattr(self, "_linearized_at", None),
                              cg_iterations=np.array(getattr(self, "iterations", None) or [], dtype=np.int64)
                              if hasattr(self, "iterations") else None)

    def restore(self, state: dict) -> None:
        if "linearized_trial" in state:
            self._last, self._linearized_at = int(state["linearized_trial"]), np.array(state["linearized_at"], float)
            self.model.linearize(self._linearized_at)
        if "cg_iterations" in state:
            self.iterations = [int(n) for n in state["cg_iterations"]]


@register
class Gradient(_Relinearized):
    """Gradient ILC on the model's Jacobian (steepest descent of ||e||^2 / 2).

    Update law, all channels at once::

        u_{k+1} = u_k + beta H' e_k

    with H the Jacobian of the model's trial map at the linearization point (T for a linear
    model; for an FMU model re-taken at u_k every ``relinearize`` trials).  Index convention: lifted
    over the whole trial; sample t of u_{k+1} gets the errors of samples t, t+1, ... (H' is anti-causal).

    Convergence: with an exact linear model e_{k+1} = (I - beta T T') e_k, monotone in the 2-norm
    for 0 < beta < 2 / sigma_max(T)^2 (the directions of T's zero singular values, e.g. the last
    inputs behind a delay, keep their value).  With model error the error evolves as
    e_{k+1} = (I - beta T_plant H') e_k: monotone while ||I - beta T_plant H'|| < 1.
    """

    name: typing.ClassVar[str] = "gradient"

    @dataclass(frozen=True)
    class Params:
        beta: float = field(default=1.0, metadata={"doc": "step size beta", "gt": 0.0})
        relinearize: int = field(default=1, metadata={"doc": "re-take an FMU model's Jacobian every this many "
                                                              "trials (a linear model's never changes)", "ge": 1})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})

    def __init__(self, problem: Problem, params: Params):
        self.problem, self.params = problem, params
        self.model = _model(problem, self.name)
        self._last = None

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        self._linearize(k, u)
        return u + self.params.beta * self.model.vjp(e)


@register
class GaussNewton(_Relinearized):
    """Gauss-Newton (norm-optimal) ILC on the model's Jacobian, solved matrix-free by conjugate gradients.

    Each update minimises, on the model linearized at u_k, all channels at once::

        J(D) = w_e ||e_k - H D||^2 + rho ||D||^2 + w_u ||u_k + D||^2,      u_{k+1} = u_k + D
        =>   (w_e H'H + (rho + w_u) I) D = w_e H' e_k - w_u u_k

    solved by CG (scipy.sparse.linalg.cg on a LinearOperator of H'H v = vjp(jvp(v))) to the
    relative residual ``tol``.  ``products = "directional"`` takes H v from directional finite
    differences on an FMU model (two model trials per CG iteration) and H' w from its lifted
    Jacobian; ``"lifted"`` takes both from the lifted Jacobian (no model trial inside the solve).
    With a linear model H = T and this is noilc (w_e = q, rho = r, w_u = 0) or quadratic
    (w_e = w_e, rho = lam, w_u = rho of quadratic).  Index convention: lifted over the whole trial.

    Convergence: with an exact linear model e_{k+1} = rho (rho I + w_e T T')^-1 e_k for w_u = 0:
    monotone for every rho > 0 (the error components along T's singular values s_i shrink by
    rho / (rho + w_e s_i^2)); with model error, monotone while
    ||I - w_e T_plant (w_e H'H + rho I)^-1 H'|| < 1, which a larger rho makes easier to meet.
    """

    name: typing.ClassVar[str] = "gauss_newton"

    @dataclass(frozen=True)
    class Params:
        rho: float = field(default=0.01, metadata={"doc": "weight on the input change D = u_{k+1} - u_k", "ge": 0.0})
        w_e: float = field(default=1.0, metadata={"doc": "weight on the predicted error", "gt": 0.0})
        w_u: float = field(default=0.0, metadata={"doc": "weight on the input u_{k+1} itself", "ge": 0.0})
        relinearize: int = field(default=1, metadata={"doc": "re-take an FMU model's Jacobian every this many "
                                                              "trials (a linear model's never changes)", "ge": 1})
        products: typing.Literal["directional", "lifted"] = field(default="directional", metadata={
            "doc": "H v inside the solve: directional finite differences on the model FMU, or the lifted Jacobian"})
        tol: float = field(default=1e-8, metadata={"doc": "CG: relative residual to stop at", "gt": 0.0, "lt": 1.0})
        maxiter: int = field(default=100, metadata={"doc": "CG: most iterations per update", "ge": 1, "le": 100000})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})

    def __init__(self, problem: Problem, params: Params):
        self.problem, self.params = problem, params
        if not params.rho + params.w_u > 0:
            raise RecipeError(f"[learner] {self.name}: rho + w_u must be > 0 (else w_e H'H is singular wherever the "
                              "model has a delay) but both are 0")
        self.model = _model(problem, self.name)
        self._last = None
        self.iterations: list[int] = []     # CG iterations of each update

    def _jvp(self, v: np.ndarray) -> np.ndarray:
        if self.params.products == "lifted" and getattr(self.model, "kind", "") == "fmu":
            J = self.model.lifted()
            return (J @ v.ravel(order="F")).reshape(v.shape, order="F")
        return self.model.jvp(v)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        from scipy.sparse.linalg import LinearOperator, cg

        p = self.params
        self._linearize(k, u)
        shape, size = u.shape, u.size
        damping = p.rho + p.w_u
        count = [0]

        def normal(x):
            count[0] += 1
            v = np.asarray(x, dtype=float).reshape(shape, order="F")
            return (p.w_e * self.model.vjp(self._jvp(v)) + damping * v).ravel(order="F")

        rhs = (p.w_e * self.model.vjp(e) - p.w_u * u).ravel(order="F")
        if not np.any(rhs):
            return u.copy()
        step, info = cg(LinearOperator((size, size), matvec=normal, dtype=float), rhs, rtol=p.tol, atol=0.0,
                        maxiter=p.maxiter)
        self.iterations.append(count[0])
        return u + step.reshape(shape, order="F")
