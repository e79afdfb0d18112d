"""Basis-function ILC (task flexibility, after Bolder & Oomen): learn the parameters of a feedforward
built from the reference, so that what is learned carries over to another reference."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from ..errors import RecipeError
from .protocol import Problem, optional_state
from .registry import register
from .gradient import _model

#: the reference's derivatives a basis may use, by name, and their order
DERIVATIVES = {"velocity": 1, "acceleration": 2, "jerk": 3, "snap": 4}


def basis_matrix(r: np.ndarray, step: float, derivatives: tuple[str, ...], fir: int) -> tuple[np.ndarray, list[str]]:
    """Psi(r) of one channel.

    Parameters
    ----------
    r : ndarray, shape (N,)
    step : float
        Sample time h (s).
    derivatives : tuple of str
        Names from :data:`DERIVATIVES`, by repeated second-order central differences (numpy.gradient).
    fir : int
        Each derivative also delayed by 1..fir samples (held at its first value before the start).

    Returns
    -------
    psi : ndarray, shape (N, p)
    names : list of str
    """
    columns, names = [], []
    d = np.asarray(r, dtype=float)
    derived = {}
    for order in range(1, max(DERIVATIVES[n] for n in derivatives) + 1):
        d = np.gradient(d, step, edge_order=2)
        derived[order] = d
    for name in derivatives:
        x = derived[DERIVATIVES[name]]
        columns.append(x)
        names.append(name)
        for lag in range(1, fir + 1):
            columns.append(np.concatenate([np.full(lag, x[0]), x[:-lag]]))
            names.append(f"{name}[t-{lag}]")
    return np.column_stack(columns), names


@register
class Basis:
    """Basis-function ILC: u = Psi(r) theta, theta learned by the norm-optimal update projected on the basis.

    Psi(r) holds per channel the reference's ``derivatives`` (velocity r', acceleration r'', jerk,
    snap; second-order central differences of the sampled r) and, with ``fir`` > 0, each delayed by
    1..fir samples (a short FIR on every derivative).  With G = H Psi (H the model's Jacobian, its
    columns H psi_i from ``jvp``; for an FMU model re-taken every ``relinearize`` trials) and the
    columns of Psi scaled to unit RMS (rho acts on the scaled parameters)::

        theta_{k+1} = theta_k + (w_e G'G + rho I)^-1 w_e G' e_k,        u_{k+1} = Psi(r) theta_{k+1}

    i.e. norm-optimal ILC restricted to u in the range of Psi (Bolder & Oomen).  Index convention:
    the whole trial at once, no shift (Psi(r)(t) uses r around t).  A new reference r* gets the
    feedforward Psi(r*) theta (:meth:`feedforward`), which is what ``[evaluate]`` runs.  When the ILC
    signal is the plant input itself (``ilc_enters = "input"``) it is r + Psi(r) theta.

    Convergence: with an exact model the parameter error shrinks by (w_e G'G + rho I)^-1 rho per trial
    (eigenvalues rho / (rho + w_e s_i^2) < 1 for s_i > 0): monotone, to the least-squares theta of
    min ||e_0 - G theta||, in one trial for rho = 0.  With model error G_plant, monotone while the
    eigenvalues of I - (w_e G'G + rho I)^-1 w_e G' G_plant lie inside the unit circle.
    """

    name: typing.ClassVar[str] = "basis"

    @dataclass(frozen=True)
    class Params:
        derivatives: tuple[str, ...] = field(default=("velocity", "acceleration", "jerk"), metadata={
            "doc": "the reference's derivatives in the basis: any of velocity, acceleration, jerk, snap"})
        fir: int = field(default=0, metadata={"doc": "each derivative also delayed by 1..fir samples (a short FIR)",
                                              "ge": 0, "le": 50})
        rho: float = field(default=1e-6, metadata={"doc": "weight on the change of the (unit-RMS scaled) parameters",
                                                   "ge": 0.0})
        w_e: float = field(default=1.0, metadata={"doc": "weight on the predicted error", "gt": 0.0})
        relinearize: int = field(default=1, metadata={"doc": "re-take an FMU model's Jacobian every this many trials",
                                                      "ge": 1})

    def __init__(self, problem: Problem, params: Params):
        self.problem, self.params = problem, params
        if not params.derivatives:
            raise RecipeError("[learner] basis derivatives: expected at least one of velocity, acceleration, jerk, "
                              "snap")
        for name in params.derivatives:
            if name not in DERIVATIVES:
                from ..errors import did_you_mean

                raise RecipeError(f"[learner] basis derivatives: unknown derivative '{name}'"
                                  f"{did_you_mean(name, DERIVATIVES)}; expected any of {', '.join(DERIVATIVES)}")
        n, c = problem.n_samples, problem.n_channels
        per_channel = len(params.derivatives) * (1 + params.fir)
        order = max(DERIVATIVES[d] for d in params.derivatives)
        need = max(per_channel + 1, 2 * order + 1, params.fir + 3)
        if n < need:
            raise RecipeError(f"[learner] basis: the reference has {n} samples but a basis of {per_channel} "
                              f"function(s) ({', '.join(params.derivatives)}, fir = {params.fir}) needs at least "
                              f"{need}: expected a longer [reference]")
        self.model = _model(problem, self.name)
        self.columns: list[str] = []
        blocks = []
        for ch in range(c):
            psi, names = basis_matrix(problem.reference[:, ch], problem.step, params.derivatives, params.fir)
            blocks.append(psi)
            self.columns += [f"{name} (channel {ch})" for name in names]
        self.per_channel = per_channel
        psi = np.zeros((n * c, per_channel * c))
        for ch, block in enumerate(blocks):
            psi[ch * n:(ch + 1) * n, ch * per_channel:(ch + 1) * per_channel] = block
        rms = np.sqrt(np.mean(psi**2, axis=0)) * np.sqrt(c)
        if not np.all(rms > 0):
            bad = self.columns[int(np.argmin(rms))]
            raise RecipeError(f"[learner] basis: the basis function '{bad}' is zero over the whole reference (a "
                              "constant reference has no derivative to learn from): expected a reference that moves")
        self.scale = rms
        self.psi = psi / rms                     # unit-RMS columns, channel blocks
        self.theta_scaled = np.zeros(psi.shape[1])
        self._G = None
        self._last = None

    @property
    def theta(self) -> np.ndarray:
        """The learned parameters in physical units (input unit per unit of each basis function)."""
        return self.theta_scaled / self.scale

    def theta_table(self) -> dict:
        return {name: float(value) for name, value in zip(self.columns, self.theta)}

    def _input(self, coefficients: np.ndarray) -> np.ndarray:
        n, c = self.problem.n_samples, self.problem.n_channels
        return self._base(self.problem.reference) + (self.psi @ coefficients).reshape((n, c), order="F")

    def _base(self, reference: np.ndarray) -> np.ndarray:
        """r itself when the ILC signal is the plant input (ilc_enters = "input"), else 0: Psi theta is added."""
        return reference.copy() if self.problem.ilc_enters == "input" else np.zeros_like(reference)

    def initial_input(self) -> np.ndarray:
        return self._input(self.theta_scaled)

    def _gain(self, k: int, u: np.ndarray) -> np.ndarray:
        if self._G is None or (getattr(self.model, "kind", "linear") != "linear"
                               and k - self._last >= self.params.relinearize):
            self.model.linearize(u)
            n, c = u.shape
            cols = [self.model.jvp(self.psi[:, i].reshape((n, c), order="F")).ravel(order="F")
                    for i in range(self.psi.shape[1])]
            self._G = np.column_stack(cols)
            self._last = k
        return self._G

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        p = self.params
        G = self._gain(k, u)
        m = G.shape[1]
        A = np.vstack([np.sqrt(p.w_e) * G, np.sqrt(p.rho) * np.eye(m)])
        b = np.concatenate([np.sqrt(p.w_e) * e.ravel(order="F"), np.zeros(m)])
        step = np.linalg.lstsq(A, b, rcond=None)[0]
        self.theta_scaled = self.theta_scaled + step
        return self._input(self.theta_scaled)

    def state(self) -> dict:
        """theta, and the gain on the basis with the trial it was taken at (once taken)."""
        return optional_state(theta_scaled=self.theta_scaled, gain=self._G, gain_trial=self._last)

    def restore(self, state: dict) -> None:
        self.theta_scaled = np.array(state["theta_scaled"], dtype=float)
        self._G = np.array(state["gain"], dtype=float) if "gain" in state else None
        self._last = int(state["gain_trial"]) if "gain_trial" in state else None

    def feedforward(self, reference: np.ndarray) -> np.ndarray:
        """Psi(r*) theta for another reference r* (N*, channels) at the same sample time."""
        reference = np.asarray(reference, dtype=float)
        n, c = reference.shape
        out = self._base(reference)
        theta = self.theta
        for ch in range(c):
            psi, _ = basis_matrix(reference[:, ch], self.problem.step, self.params.derivatives, self.params.fir)
            out[:, ch] += psi @ theta[ch * self.per_channel:(ch + 1) * self.per_channel]
        return out
