"""Will a design converge?  Theorems 1-2 and condition (11) of Norrlöf & Gunnarsson, per channel.

Every built-in learner is linear in (u_k, e_k): ``u_{k+1} = A_u u_k + A_e e_k``.  With the plant's
lifted operator T (e_k = e_bar - T u_k, e_bar the error of a trial with u = 0) the ILC system is

    u_{k+1} = H u_k + A_e e_bar,     H = A_u - A_e T     (= Q(I - L T) for u_{k+1} = Q(u_k + L e_k))

and :func:`analyze` reports, for one channel:

- ``rho`` = rho(H): stable iff < 1 (Theorem 1);
- ``sigma`` = max singular value of H: < 1 gives monotone convergence of u in the 2-norm (Theorem 2);
- ``frequency`` = sup_w |Q(e^{iw})| |1 - L(e^{iw}) T(e^{iw})| for learners that are filters, with a
  zero-phase Q entering as |Qbar(e^{iw})|^2 (condition (11));
- for a lead L = kappa q^delta with Q = 1: the kappa ranges of Theorem 1 and of condition (11);
- the predicted asymptotic error e_inf = e_bar - T u_inf, u_inf = (I - H)^-1 A_e e_bar (Lemma 3).

A_u and A_e are found by applying the learner's own update to unit vectors, so the analysis is of
the code that runs, not of a formula beside it.  That needs the dense N x N matrices; above
``dense_limit`` samples only the frequency condition is computed, and the report says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DENSE_LIMIT = 3000


@dataclass
class ChannelAnalysis:
    channel: int
    against: str
    rho: float | None = None
    sigma: float | None = None
    frequency: float | None = None
    kappa_stable: float | None = None       # upper bound of kappa for Theorem 1 (lead L, Q = 1)
    kappa_monotone: float | None = None     # upper bound of kappa for condition (11)
    asymptotic_rms: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        if self.rho is None and self.frequency is None:
            return "not analysed"
        if self.rho is not None and self.rho >= 1 - 1e-12:
            return "diverges" if self.rho > 1 + 1e-9 else "does not converge (rho = 1)"
        monotone = (self.sigma is not None and self.sigma < 1) or (self.frequency is not None and self.frequency < 1)
        if monotone:
            return "converges monotonically"
        if self.rho is None:
            return "may diverge (frequency condition fails; N too large for rho)"
        return "converges, with transient growth (rho < 1 but the monotone conditions fail)"

    def as_dict(self) -> dict:
        out = {k: getattr(self, k) for k in ("channel", "against", "rho", "sigma", "frequency", "kappa_stable",
                                             "kappa_monotone", "asymptotic_rms", "notes")}
        out["verdict"] = self.verdict
        return out


def linear_maps(learner, channel: int, n: int, n_channels: int) -> tuple[np.ndarray, np.ndarray]:
    """A_u and A_e of ``u_{k+1} = A_u u_k + A_e e_k`` for one channel, by probing ``learner.update``."""
    zero = np.zeros((n, n_channels))
    offset = learner.update(0, zero, zero, None)[:, channel]
    A_u = np.empty((n, n))
    A_e = np.empty((n, n))
    for j in range(n):
        probe = zero.copy()
        probe[j, channel] = 1.0
        A_u[:, j] = learner.update(0, probe, zero, None)[:, channel] - offset
        A_e[:, j] = learner.update(0, zero, probe, None)[:, channel] - offset
    return A_u, A_e


def lead_kappa_bounds(g: np.ndarray, delta: int, T_freq: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """kappa bounds for L = kappa q^delta, Q = 1: Theorem 1 (when Q(I - L T) is triangular, i.e.
    delta <= the plant delay, rho = |1 - kappa g(delta)|) and condition (11)
    (|1 - kappa a(w)| < 1 with a = e^{i w delta} T(e^{iw}) for all w  <=>  kappa < min 2 Re a / |a|^2)."""
    first = next((i for i, x in enumerate(g) if abs(x) > 1e-12 * np.max(np.abs(g))), None)
    stable = 2.0 / g[delta] if first is not None and delta <= first and g[delta] > 0 else 0.0
    a = np.exp(1j * w * delta) * T_freq
    monotone = float(np.min(2 * a.real / np.abs(a) ** 2)) if np.all(a.real > 0) else 0.0
    return float(stable), max(monotone, 0.0)


def analyze(learner, T_markov: np.ndarray, e_bar: np.ndarray, channel: int, n_channels: int, against: str,
            T_freq=None, w=None, dense_limit: int = DENSE_LIMIT) -> ChannelAnalysis:
    """Analyse one channel of ``learner`` against a plant with Markov parameters ``T_markov`` (N,)."""
    from scipy.linalg import toeplitz

    n = len(T_markov)
    result = ChannelAnalysis(channel=channel, against=against)
    if hasattr(learner, "frequency_response") and T_freq is not None:
        Q, L = learner.frequency_response(channel, w)
        result.frequency = float(np.max(np.abs(Q * (1 - L * T_freq))))
        lead = getattr(learner, "lead", lambda ch: None)(channel)
        if lead is not None:
            result.kappa_stable, result.kappa_monotone = lead_kappa_bounds(T_markov, lead, T_freq, w)
    if n > dense_limit:
        result.notes.append(f"N = {n} > {dense_limit}: rho, sigma and the asymptotic error need the dense N x N "
                            "matrices and were skipped; the frequency condition stands alone")
        return result
    if getattr(learner, "in_trial", None) is not None and hasattr(learner, "lifted_equivalent"):
        learner = learner.lifted_equivalent()
        result.notes.append("analysed through its lifted equivalent (noilc with the same weights)")
    try:
        A_u, A_e = linear_maps(learner, channel, n, n_channels)
    except TypeError:
        result.notes.append("this learner needs the trial itself (e.g. estimate-based): not analysed here")
        return result
    T = toeplitz(T_markov, np.zeros(n))
    H = A_u - A_e @ T
    result.rho = float(np.max(np.abs(np.linalg.eigvals(H))))
    result.sigma = float(np.linalg.norm(H, 2))
    if result.rho < 1:
        u_inf = np.linalg.solve(np.eye(n) - H, A_e @ e_bar)
        result.asymptotic_rms = float(np.sqrt(np.mean((e_bar - T @ u_inf) ** 2)))
    return result
