"""Will a design converge?  Theorems 1-2 and condition (11) of Norrlöf & Gunnarsson, per channel.

Every built-in learner is linear in (u_k, e_k): ``u_{k+1} = A_u u_k + A_e e_k`` — or is analysed through
the linear learner its ``analysis_equivalent`` gives (``constrained``: its unconstrained QP, the limit
that bounds can only slow; ``model_free``: the gradient step its experiments estimate, one iteration
being three trials); ``estimate`` learns from eps = r - zhat and is analysed as H = Q(I - L M), M the
map from u to zhat (:func:`analyze_estimate`).  With the plant's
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
the code that runs, not of a formula beside it (a lifted learner's own dense maps are taken instead
once they reproduce its update, see :func:`linear_maps`).  That needs the dense N x N matrices; above
``dense_limit`` samples only the frequency condition is computed, and the report says so.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np

from .lifted import dense_map


#: fnoilc learner -> its lifted noilc structure (cosim.lifted.NoilcStructure), built once per learner
_NOILC_STRUCTURES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()

#: The largest iteration map (m = N - d samples) whose criteria are computed by dense algebra; above
#: it by the structure (:mod:`cosim.lifted`): O(N log N) products, Lanczos and Arnoldi iterations.
DENSE_LIMIT = 400

#: The largest N at which a learner without a structured form is probed by 2N updates for its dense
#: maps; above it only its forward products are known (rho by Arnoldi iteration, no sigma).
PROBE_LIMIT = 1200

#: A bound wider than this says the value is not determined (an ill-conditioned eigenvalue), not that it is 1
WIDE_BOUND = 1e-6

#: The verdicts, each with the criteria that give it (README, "cosim analyze"), in the order they are tried.
VERDICTS = {
    "converges monotonically": "sigma met (sigma < 1 beyond its bound, for this trial length N; then rho <= sigma < 1)",
    "diverges": "sigma not met and rho not met (rho > 1 beyond its bound)",
    "does not converge geometrically (rho = 1 to rounding)": "rho at the limit (within its bound of 1), sigma not met",
    "converges, with transient growth": "rho met, sigma not met",
    "converges; monotone at the limit (sigma = 1 to rounding)": "rho met, sigma at the limit",
    "at the limit of monotone convergence (sigma = 1 to rounding)": "rho not determined, sigma at the limit",
    "converges; monotone convergence not established": "rho met, sigma not computed or not resolved (at the limit "
                                                        "with a bound wider than 1e-6)",
    "undetermined": "rho not computed or not determinable (a bound wider than 1e-6), sigma not met, not computed "
                    "or not resolved (at the limit with a bound wider than 1e-6)",
    "not analysed": "no criterion computed (the learner needs the trial itself, or N x channels too large)",
}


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
    asymptotic_controlled_rms: float | None = None   # r - z, when the learner's error is another (estimate)
    notes: list[str] = field(default_factory=list)
    map: str = "Q(I - L T)"                 # the iteration map rho and sigma are of
    samples: int | None = None              # the m = N - d samples H acts on
    criteria: dict = field(default_factory=dict)   # name -> cosim.lifted.Criterion

    def set(self, name: str, criterion) -> None:
        self.criteria[name] = criterion
        setattr(self, name, criterion.value)

    def status(self, name: str) -> str | None:
        criterion = self.criteria.get(name)
        return None if criterion is None else criterion.status

    @property
    def verdict(self) -> str:
        return self.judge()[0]

    def judge(self) -> tuple[str, str]:
        """The verdict and the criteria that gave it (:data:`VERDICTS`): from rho and sigma of this
        trial length only; the frequency condition (N -> infinity) never decides it."""
        from .lifted import AT_LIMIT, MET, NOT_MET

        rho, sigma = self.status("rho"), self.status("sigma")
        at = f" at N = {self.samples}" if self.samples else ""
        if rho is None and sigma is None:
            if "frequency" in self.criteria:
                return "undetermined", (f"neither rho nor sigma computed; the N -> infinity frequency condition is "
                                        f"{self.status('frequency')}")
            return "not analysed", "no criterion computed"
        if sigma == MET:
            return "converges monotonically", f"sigma < 1 beyond its bound{at} (so rho <= sigma < 1)"
        if rho == NOT_MET:
            return "diverges", "rho > 1 beyond its bound"
        if sigma == AT_LIMIT and self.criteria["sigma"].bound > WIDE_BOUND:
            # an interval the iterations left around 1, not rounding: it says neither monotone nor not
            s = self.criteria["sigma"]
            if rho == MET:
                return ("converges; monotone convergence not established",
                        f"rho < 1; sigma = {s.value:.10g} +- {s.bound:.2g} is not resolved (a bound wider than 1e-6)")
            return "undetermined", (f"sigma = {s.value:.10g} +- {s.bound:.2g} is not resolved (a bound wider than "
                                    "1e-6) and rho is not determined" + self._frequency_hint())
        if rho == AT_LIMIT and self.criteria["rho"].bound <= WIDE_BOUND:
            return "does not converge geometrically (rho = 1 to rounding)", "rho lies within its rounding bound of 1"
        if rho == AT_LIMIT:
            return "undetermined", (f"rho = {self.rho:.6g} is ill-conditioned (bound {self.criteria['rho'].bound:.3g}): "
                                    "this far-from-normal map's eigenvalues are not determined to rounding"
                                    + (", and sigma > 1" if sigma == NOT_MET else "") + self._frequency_hint())
        if rho == MET and sigma == NOT_MET:
            return "converges, with transient growth", f"rho < 1 but sigma > 1{at}"
        if sigma == AT_LIMIT and rho == MET:
            return ("converges; monotone at the limit (sigma = 1 to rounding)",
                    "sigma lies within its rounding bound of 1 and rho < 1")
        if sigma == AT_LIMIT and rho is None:
            return ("at the limit of monotone convergence (sigma = 1 to rounding)",
                    "sigma lies within its rounding bound of 1, so rho <= 1 + that bound; rho itself not determined")
        if rho == MET:
            return "converges; monotone convergence not established", "rho < 1; sigma not computed"
        return "undetermined", "rho not computed or not determinable and sigma >= 1" + self._frequency_hint()

    def _frequency_hint(self) -> str:
        status = self.status("frequency")
        return "" if status is None else f"; the N -> infinity frequency condition is {status}"

    def as_dict(self) -> dict:
        out = {k: getattr(self, k) for k in ("channel", "against", "rho", "sigma", "frequency", "kappa_stable",
                                             "kappa_monotone", "asymptotic_rms", "asymptotic_controlled_rms", "notes", "map",
                                             "samples")}
        out["criteria"] = {name: c.as_dict() for name, c in self.criteria.items()}
        out["verdict"], out["because"] = self.judge()
        return out


def linear_maps(learner, channel: int, n: int, n_channels: int) -> tuple[np.ndarray, np.ndarray]:
    """A_u and A_e of ``u_{k+1} = A_u u_k + A_e e_k`` for one channel, as dense N x N matrices.

    A learner whose update is a dense lifted operator (``quadratic``, ``noilc``) exposes it as
    ``learner.linear_maps(channel)``: those maps are used only after they reproduce ``learner.update``
    on a random (u, e) pair, so the analysis stays of the code that runs; any other learner (or one
    whose maps disagree with its update) is probed unit vector by unit vector.  :func:`analyze` forms
    neither above :data:`DENSE_LIMIT`: it uses :func:`structured_maps`.

    Parameters
    ----------
    learner
        The learner, with ``update(k, u, e, trial)``.
    channel, n, n_channels : int
        The channel analysed, the samples per trial and the number of channels.

    Returns
    -------
    A_u, A_e : numpy.ndarray
        The two N x N matrices.
    """
    exposed = getattr(learner, "linear_maps", None)
    if exposed is not None:
        A_u, A_e = exposed(channel)
        if A_u.shape == A_e.shape == (n, n) and reproduces(learner, dense_map(A_u), dense_map(A_e), channel, n,
                                                           n_channels):
            return A_u, A_e
    return probe_maps(learner, channel, n, n_channels)


def reproduces(learner, A_u, A_e, channel: int, n: int, n_channels: int, amplitude: float = 1.0) -> bool:
    """Whether the maps A_u, A_e (:class:`cosim.lifted.LinearMap`) give ``learner.update`` on a random
    (u, e) pair of this channel, to 1e-9 sqrt(N) of the update's scale."""
    zero = np.zeros((n, n_channels))
    offset = learner.update(0, zero, zero, None)[:, channel]
    rng = np.random.default_rng(0)
    u, e = zero.copy(), zero.copy()
    u[:, channel], e[:, channel] = amplitude * rng.standard_normal((2, n))
    probed = learner.update(0, u, e, None)[:, channel] - offset
    ours = A_u.matvec(u[:, channel]) + A_e.matvec(e[:, channel])
    scale = max(np.max(np.abs(probed)), np.max(np.abs(ours)), amplitude * 1e-300)
    return bool(np.all(np.isfinite(ours)) and np.max(np.abs(ours - probed)) <= 1e-9 * scale * np.sqrt(n))


def probe_maps(learner, channel: int, n: int, n_channels: int) -> tuple[np.ndarray, np.ndarray]:
    """A_u and A_e by applying ``learner.update`` to each of the 2N unit vectors (any linear learner)."""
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


def structured_maps(learner, channel: int, n: int):
    """A_u and A_e of a built-in linear learner as :class:`cosim.lifted.LinearMap` (products and their
    transposes by the learner's own filters, shifts, inverses and factors), or None for a learner
    without a known structure.  :func:`learner_maps` checks them against the learner's update."""
    from . import lifted

    name = getattr(learner, "name", "")
    p = getattr(learner, "params", None)

    def q(cutoff, order, edges="steady"):
        return lifted.identity(n) if cutoff is None else lifted.zero_phase(n, order, cutoff, edges)

    def ell(op):
        inner = lifted.shift_ahead(n, op.delta[channel]) if op.kind == "lead" else \
            lifted.stable_inverse(n, op.inverses[channel])
        return inner.scaled(op.kappa[channel])

    if name == "heuristic":
        Q = q(p.q_cutoff, p.q_order)
        return Q, Q @ lifted.shift_ahead(n, learner.delta[channel]).scaled(learner.kappa[channel])
    if name == "inverse":
        Q = q(p.q_cutoff, p.q_order)
        return Q, Q @ ell(learner.L)
    if name in ("filtered", "forgetting", "decreasing_gain"):
        Q = q(p.q_cutoff, p.q_order, p.q_edges)
        QL = Q @ ell(learner.L)
        if name == "filtered":
            return Q, QL
        if name == "decreasing_gain":
            return Q, QL.scaled(learner.gain(0))
        keep = 1.0 - p.alpha
        return Q.scaled(keep), (QL if p.variant == "input" else QL.scaled(keep))
    if type(learner).__name__ == "_GradientStep":        # model_free's analysis equivalent
        Q = q(p.q_cutoff, p.q_order)
        return Q, (Q @ lifted.LowerToeplitz(learner.g).map().T).scaled(learner.learner.beta[channel])
    if name in ("quadratic", "noilc") and hasattr(learner, "factor"):
        return lifted.quadratic_maps(learner, channel)
    return None


def learner_maps(learner, channel: int, n: int, n_channels: int):
    """A_u, A_e (:class:`cosim.lifted.LinearMap`) and how they were found: ``"structured"`` (checked
    against the update), ``"dense"`` (probed or the learner's own matrices, N <= :data:`PROBE_LIMIT`)
    or ``"forward"`` (the learner's update itself: no transpose)."""
    from . import lifted

    maps = structured_maps(learner, channel, n)
    if maps is not None:
        # small inputs: a clipping learner (noilc's u_min/u_max) is analysed within its bounds
        amplitude = 1e-6 if getattr(learner, "clip", None) is not None else 1.0
        if reproduces(learner, *maps, channel, n, n_channels, amplitude):
            return maps[0], maps[1], "structured"
    if n <= PROBE_LIMIT or getattr(learner, "linear_maps", None) is not None:
        A_u, A_e = linear_maps(learner, channel, n, n_channels)
        return lifted.dense_map(A_u, "A_u"), lifted.dense_map(A_e, "A_e"), "dense"
    zero = np.zeros((n, n_channels))
    offset = learner.update(0, zero, zero, None)[:, channel]

    def through_update(which):
        def mv(v):
            v = np.asarray(v, dtype=float)
            columns = v[:, None] if v.ndim == 1 else v
            out = np.empty_like(columns)
            for j in range(columns.shape[1]):
                x = zero.copy()
                x[:, channel] = columns[:, j]
                args = (x, zero) if which == "u" else (zero, x)
                out[:, j] = learner.update(0, *args, None)[:, channel] - offset
            return out[:, 0] if v.ndim == 1 else out
        return lifted.LinearMap(n, mv, None, None, "A_" + which)

    return through_update("u"), through_update("e"), "forward"


def iteration_map(A_u, A_e, T_markov: np.ndarray, d: int):
    """H = A_u - A_e T on u(0..N-1-d) against e(d..N-1) (:func:`analyze`), a :class:`cosim.lifted.LinearMap`."""
    from .lifted import LinearMap, LowerToeplitz

    n = len(T_markov)
    m = n - d
    T = LowerToeplitz(T_markov[d:])

    def mv(v):
        v = np.asarray(v, dtype=float)
        u = np.zeros((n,) + v.shape[1:])
        u[:m] = v
        e = np.zeros_like(u)
        e[d:] = -T.matvec(v)
        return (A_u.matvec(u) + A_e.matvec(e))[:m]

    def rmv(w):
        w = np.asarray(w, dtype=float)
        full = np.zeros((n,) + w.shape[1:])
        full[:m] = w
        return A_u.rmatvec(full)[:m] - T.rmatvec(A_e.rmatvec(full)[d:])

    upper = None if A_u.upper is None or A_e.upper is None else max(A_u.upper, A_e.upper - d)
    return LinearMap(m, mv, None if A_u.rmatvec is None or A_e.rmatvec is None else rmv, upper, "H"), T


def blocked_directions(H, g: np.ndarray, zeros, tol: float = WIDE_BOUND):
    """The input directions a non-minimum-phase M blocks, or None: each candidate zero z outside the unit
    circle is refined by Newton's method to a zero of G(z) = sum_k g(k) z^-k (g the Markov parameters
    H's T takes, from the diagonal on); u(t) = z^(t - m + 1) (real and imaginary parts for a complex z)
    then reaches the output only through G(z) and the trial's start, |z|^-m.  Those with
    ||H v - v|| <= ``tol`` are returned as (V, ||H V - V||, the zeros), V orthonormal (m, p)."""
    m = H.n
    k = np.arange(len(g))
    found, columns = [], []
    for z0 in np.atleast_1d(np.asarray(zeros, dtype=complex)):
        if abs(z0) <= 1.0 + 1e-6:
            continue
        z = z0
        with np.errstate(all="ignore"):
            for _ in range(20):
                powers = z ** -k.astype(float)
                value, slope = np.sum(g * powers), np.sum(-k * g * powers / z)
                if slope == 0 or not np.isfinite(value) or not np.isfinite(slope):
                    break
                step = value / slope
                z = z - step
                if not np.isfinite(z) or abs(z) <= 1.0 or abs(step) <= 1e-15 * abs(z):
                    break
        if not np.isfinite(z) or not 1.0 + 1e-6 < abs(z) < 1e6 or any(abs(z - f) <= 1e-9 * abs(z) or abs(z - np.conj(f)) <= 1e-9 * abs(z) for f in found):
            continue
        t = np.arange(m) - (m - 1)
        with np.errstate(all="ignore"):
            v = z ** t.astype(float)
        if abs(z.imag) > 1e-12 * abs(z):
            columns += [v.real, v.imag]
        else:
            z = complex(z.real, 0.0)
            columns.append(v.real)
        found.append(z)
    if not columns:
        return None
    V = np.column_stack(columns)
    if not np.all(np.isfinite(V)):
        return None
    V, _ = np.linalg.qr(V)
    image = np.asarray(H.matvec(V))
    if not np.all(np.isfinite(image)):
        return None
    residual = float(np.linalg.norm(image - V, 2))
    if not residual <= tol:
        return None
    return V, residual, [z.real if z.imag == 0 else z for z in found]


def deflated(H, V: np.ndarray):
    """P H P, P = I - V V' (V orthonormal): H on the orthogonal complement of the directions V it keeps
    (H V = V: in the basis (V, V_perp) H is block upper triangular, so P H P has H's other eigenvalues,
    and P (u_k - u*) evolves by it alone)."""
    from .lifted import LinearMap

    def project(x):
        x = np.asarray(x, dtype=float)
        return x - V @ (V.T @ x)

    rmv = None if H.rmatvec is None else (lambda w: project(H.rmatvec(project(w))))
    return LinearMap(H.n, lambda v: project(H.matvec(project(v))), rmv, None, f"P {H.label} P")


def lead_kappa_bounds(g: np.ndarray, delta: int, T_freq: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """kappa bounds for L = kappa q^delta, Q = 1: Theorem 1 (when Q(I - L T) is triangular, i.e.
    delta <= the plant delay, rho = |1 - kappa g(delta)|) and condition (11)
    (|1 - kappa a(w)| < 1 with a = e^{i w delta} T(e^{iw}) for all w  <=>  kappa < min 2 Re a / |a|^2)."""
    first = plant_delay(g)
    if delta < first:
        stable = 0.0                       # the diagonal of Q(I - L T) is 1: rho = 1 for every kappa
    elif delta == first:
        stable = 2.0 / g[delta] if g[delta] > 0 else 0.0
    else:
        stable = None                      # L leads past the delay: Q(I - L T) is not triangular
    a = np.exp(1j * w * delta) * T_freq
    monotone = float(np.min(2 * a.real / np.abs(a) ** 2)) if np.all(a.real > 0) else 0.0
    return stable, max(monotone, 0.0)


def plant_delay(g: np.ndarray) -> int:
    """Index of the first Markov parameter that is not zero (relative to the largest)."""
    big = np.max(np.abs(g))
    return int(np.argmax(np.abs(g) > 1e-12 * big)) if big > 0 else 0


def spectral_radius_matrix_free(learner, T_markov: np.ndarray, channel: int, n_channels: int) -> float:
    """rho(H) on the reachable inputs from the learner's update alone (Arnoldi iteration on its forward
    products, each one update and one FFT convolution)."""
    from .lifted import rho_arnoldi

    n = len(T_markov)
    d = plant_delay(T_markov)
    A_u, A_e, _ = learner_maps(learner, channel, n, n_channels)
    H, _ = iteration_map(A_u, A_e, T_markov, d)
    return rho_arnoldi(H, None, 1.0).value


def analyze(learner, T_markov: np.ndarray, e_bar: np.ndarray, channel: int, n_channels: int, against: str,
            T_freq=None, w=None, dense_limit: int = DENSE_LIMIT, g_error: float | None = None, T_at=None,
            maps=None, controlled=None, zeros=None) -> ChannelAnalysis:
    """Analyse one channel of ``learner`` against a plant with Markov parameters ``T_markov`` (N,).

    Parameters
    ----------
    learner
        The built learner.
    T_markov : ndarray (N,)
        The Markov parameters g(0..N-1) of the system analysed against.
    e_bar : ndarray (N,)
        This channel's error of a trial with u = 0.
    channel, n_channels : int
    against : str
        What ``T_markov`` is, for the report.
    T_freq, w : ndarray, optional
        T(e^{iw}) on the grid w, for the frequency condition.
    dense_limit : int
        Iteration maps of at most this many samples are analysed by dense algebra.
    g_error : float, optional
        A bound of each Markov parameter's error (an impulse response measured on an FMU carries its
        outputs' rounding divided by the impulse); default: 4 N eps max |g|, the recursion's own.
    T_at : callable, optional
        w -> T(e^{iw}) anywhere, to refine the frequency condition (default: the DTFT of ``T_markov``).
    maps : tuple, optional
        (A_u, A_e, how) from :func:`learner_maps`, when the caller has them already.
    controlled : tuple, optional
        (g_z, ez_bar): the Markov parameters from u to the controlled output and its error r - z of the
        trial with u = 0, when the learner's error is another signal (``estimate``: eps = r - zhat); the
        predicted asymptotic controlled error r - z is then noted too.
    zeros : array, optional
        Candidate zeros of T outside the unit circle (e.g. the nominal model's): each one refined to a
        zero of ``T_markov``'s transfer function whose input direction u(t) ~ z^t H keeps (eigenvalue 1
        to within a bound of 1e-6, :func:`blocked_directions`) is taken out, as the delay's samples are.
    """
    from . import lifted

    n = len(T_markov)
    result = ChannelAnalysis(channel=channel, against=against)
    scale_g = float(np.max(np.abs(T_markov))) if n else 0.0
    if g_error is None:
        g_error = 4.0 * n * lifted.EPS * scale_g
    equivalent = getattr(learner, "analysis_equivalent", None)
    if equivalent is not None:   # a learner analysed through a linear stand-in (see cosim.learners)
        learner, note = equivalent(T_markov, T_freq)
        result.notes.append(note)
        maps = None
    if hasattr(learner, "frequency_response") and T_freq is not None:
        T_at = T_at or (lambda x: lifted.dtft(T_markov, x))

        def response(x, T):
            Q, L = learner.frequency_response(channel, x)
            if np.shape(L) != np.shape(x) or np.shape(Q) != np.shape(x):
                return np.zeros(np.shape(x))     # a response known on the grid only: no refinement
            return np.abs(Q) * np.abs(1 - L * T)

        criterion = lifted.frequency_sup(response(w, T_freq), w, lambda x: response(x, T_at(x)))
        Q, L = learner.frequency_response(channel, w)
        criterion.bound += float(np.max(np.abs(Q) * np.abs(L))) * n * g_error
        result.set("frequency", criterion)
        lead = getattr(learner, "lead", lambda ch: None)(channel)
        if lead is not None:
            result.kappa_stable, result.kappa_monotone = lead_kappa_bounds(T_markov, lead, T_freq, w)
    if getattr(learner, "in_trial", None) is not None and hasattr(learner, "lifted_equivalent"):
        if n > dense_limit and getattr(learner, "name", "") == "fnoilc":
            # its lifted equivalent's Cholesky factors cost O(N^3) per channel, more than the run:
            # the same noilc through conjugate gradients on FFT products instead
            structure = _NOILC_STRUCTURES.get(learner)
            if structure is None:
                structure = _NOILC_STRUCTURES[learner] = lifted.NoilcStructure(
                    learner.problem.model, n, learner.params.q, learner.params.r)
            learner = structure
            maps = (*structure.maps(channel), "structured")
            result.notes.append("analysed through its lifted equivalent (noilc with the same weights; F^-1 by "
                                "conjugate gradients, their residual times cond(F) added to the bounds)")
        else:
            learner = learner.lifted_equivalent()
            result.notes.append("analysed through its lifted equivalent (noilc with the same weights)")
            maps = None
    if getattr(learner, "clip", None) is not None:
        result.notes.append("analysed within its clipping bounds (u_min/u_max): clipping voids these criteria "
                            "once a bound is active")
    try:
        A_u, A_e, how = maps if maps is not None else learner_maps(learner, channel, n, n_channels)
    except TypeError:
        result.notes.append("this learner needs the trial itself (e.g. estimate-based): not analysed here")
        return result
    # The last d inputs (d the plant's delay) never reach the output within the trial and the first d
    # errors never depend on u: as in the papers' lifted form, H acts on u(0..N-1-d) against
    # e(d..N-1), with g(d) on the diagonal of T.  (With Q = 1 this is exact: the excluded inputs
    # just keep their value; with a Q filter it neglects their feedback into the rest through Q.)
    d = plant_delay(T_markov)
    m = n - d
    result.samples = m
    H, T = iteration_map(A_u, A_e, T_markov, d)
    if d:
        result.notes.append(f"plant delay d = {d}: analysed on u(0..N-1-d) against e(d..N-1)")
    deflation = 0.0
    blocked = blocked_directions(H, T_markov[d:], zeros) if zeros is not None and len(zeros) else None
    if blocked is not None:
        V, deflation, found = blocked
        H = deflated(H, V)
        result.map = "P Q(I - L M) P"
        listed = ", ".join(f"{z:.6g}" for z in found)
        result.notes.append(
            f"{V.shape[1]} input direction(s) u(t) ~ z^(t - m + 1), z = {listed} (zeros of M outside the unit circle), "
            f"reach the output by less than rounding: H keeps them (H v = v to {deflation:.1e}), as it keeps the last "
            "d samples; analysed on their orthogonal complement (P the projector onto it; the deflation's residual "
            "is in the bounds)")
    # ||A_e|| turns the Markov parameters' error into one of H: ||dH|| <= ||A_e|| ||dT|| <= ||A_e|| N g_error
    dense = m <= dense_limit
    if dense:
        M = H.dense()
    # the lifted quadratic learners' structure (lifted.quadratic_bounds): sigma of the model's part in
    # closed form, ||A_e|| bounded without iterating
    bounds = lifted.quadratic_bounds(learner, channel, T_markov, d) if how == "structured" and not dense else None
    if bounds is not None and isinstance(learner, lifted.NoilcStructure):
        bounds.solver_error = lambda: learner.condition(channel) * float(learner.residual[channel])
    # a few Lanczos steps: the error term needs ||A_e|| to a few digits only
    if bounds is not None:
        A_e_norm = bounds.A_e_norm
    elif A_e.rmatvec is not None:
        # its value plus its bound: an upper estimate even where 12 steps leave it unconverged
        estimate = lifted.sigma_lanczos(A_e, tol=1e-3, steps=12, threshold=None)
        A_e_norm = estimate.value + estimate.bound
    else:    # a rough scale without a transpose
        A_e_norm = float(np.linalg.norm(A_e.matvec(np.ones(n)))) / np.sqrt(n) * 10
    data = A_e_norm * n * g_error + deflation
    method = {"structured": "structured products", "dense": "the learner's dense maps",
              "forward": "the learner's update (no transpose)"}[how]
    if dense:
        sigma = lifted.sigma_dense(M)
        sigma.bound += data
        result.set("sigma", sigma)
        if H.upper is not None and H.upper <= 0:
            rho = lifted.Criterion(float(np.max(np.abs(np.diag(M)))), lifted.roundoff(m, sigma.value) + data,
                                   "diagonal of a lower-triangular map")
        else:
            rho = lifted.rho_dense(M, sigma.value)
            rho.bound += data * rho.bound / max(lifted.roundoff(m, sigma.value), 1e-300)
        result.set("rho", rho)
    else:
        result.notes.append(f"m = {m} > {dense_limit}: criteria from {method} (no N x N matrix formed)")
        if bounds is not None:
            _quadratic_criteria(result, H, bounds, data)
        elif H.rmatvec is not None:
            result.set("sigma", lifted.sigma_lanczos(H, extra=data))
        else:
            result.notes.append("sigma needs the map's transpose, which this learner's update does not give")
        scale = result.sigma if result.sigma is not None else 1.0
        if bounds is not None:
            pass                       # rho set with sigma by _quadratic_criteria
        else:
            rho = lifted.rho_triangular(H, scale) if H.upper is not None and H.upper <= 0 else None
            if rho is not None:
                rho.bound += data
            elif result.status("sigma") in (lifted.MET, lifted.AT_LIMIT):
                # rho <= sigma + its bound decides Theorem 1 (met) or leaves rho within that bound of 1 at
                # most; Arnoldi iteration on a map this close to the unit circle would not settle it either
                rho = lifted.Criterion(None, 0.0, "bounded by sigma (rho <= sigma)")
            else:
                rho = lifted.rho_arnoldi(H, result.sigma, scale)
                if np.isfinite(rho.bound):
                    rho.bound += data * rho.bound / max(lifted.roundoff(m, scale), 1e-300)
                if rho.status not in (lifted.MET, lifted.NOT_MET) and H.rmatvec is not None \
                        and result.sigma is not None:
                    # an eigenvalue Arnoldi cannot pin down (a far-from-normal H): its powers may still
                    # be shown to contract, which is Theorem 1 at this N
                    power = lifted.rho_power_bound(H, result.sigma, extra=data)
                    if power.status == lifted.MET:
                        rho = power
            result.set("rho", rho)
    if "sigma" in result.criteria:    # rho <= sigma: an ill-conditioned eigenvalue is still bounded by it
        rho = result.criteria["rho"]
        by_sigma = result.sigma + result.criteria["sigma"].bound
        rho.upper = by_sigma if rho.upper is None else min(rho.upper, by_sigma)
    rho_ok = result.status("rho") == lifted.MET
    if rho_ok and bounds is not None and float(learner.w_u[channel]) == 0:
        # noilc: (I - H) u = A_e e_bar is F^-1 w_e T_m'(T_p u - e_bar) = 0, so T_p u_inf = e_bar on
        # e(d..N-1) (T_m' is invertible there): the limit tracks exactly, however slowly it is reached
        result.asymptotic_rms = float(np.sqrt(np.sum(e_bar[:d] ** 2) / n))
        result.notes.append("asymptotic error from the structure: w_u = 0, so e_inf = 0 on e(d..N-1)")
    elif rho_ok:
        b = A_e.matvec(e_bar)[:m]
        if blocked is not None:
            b = b - blocked[0] @ (blocked[0].T @ b)
        if dense:
            u_inf = np.linalg.solve(np.eye(m) - M, b)
        elif result.criteria["rho"].value is None and result.criteria["rho"].method.startswith("bounded by ||H^"):
            # rho is only bounded, by H's powers: GMRES on (I - H) converges about as slowly as those
            # powers contract, at more cost than the run that shows the limit
            u_inf = None
            result.notes.append("asymptotic error not computed: rho < 1 is known from ||H^k||^(1/k) only, and "
                                "(I - H) u = b is as slow to solve as the iteration is to settle (run it and watch)")
        else:
            u_inf = _fixed_point(H, b)
            if u_inf is None:
                result.notes.append("the asymptotic error's solve (I - H) u = b did not converge (GMRES)")
        if u_inf is not None:
            e_inf = np.concatenate([e_bar[:d], e_bar[d:] - T.matvec(u_inf)])
            result.asymptotic_rms = float(np.sqrt(np.mean(e_inf**2)))
            if controlled is not None:
                g_z, ez_bar = controlled
                u_full = np.zeros(n)
                u_full[:m] = u_inf
                G_z = lifted.LowerToeplitz(g_z)
                ez_inf = np.asarray(ez_bar, dtype=float) - G_z.matvec(u_full)
                kept = ""
                if blocked is not None:
                    reach = float(np.linalg.norm(G_z.matvec(np.vstack([blocked[0], np.zeros((d, blocked[0].shape[1]))]))))
                    if reach > 1e-9 * max(1.0, float(np.max(np.abs(ez_bar)))):
                        kept = f", plus what the kept direction(s) give z (|G_z v| = {reach:.2g}: not predicted)"
                result.asymptotic_controlled_rms = float(np.sqrt(np.mean(ez_inf ** 2)))
                result.notes.append("the predicted asymptotic error is the learner's, eps = r - zhat; the controlled "
                                    f"one is r - z{kept}")
    return result


def _quadratic_criteria(result: ChannelAnalysis, H, bounds, data: float) -> None:
    """sigma and rho of a lifted quadratic learner's H = lam F^-1 + A_e D (:func:`cosim.lifted.quadratic_bounds`).

    Against its own model (D = 0) H is symmetric: rho = sigma, both from the closed form.  Otherwise
    sigma lies within ||A_e D|| of that form's interval; block Lanczos narrows it when that does not
    decide it, and rho <= sigma(lam F^-1) + ||A_e D|| (Bauer-Fike: lam F^-1 is symmetric)."""
    from . import lifted

    lo, hi = max(0.0, bounds.lo - bounds.delta), bounds.hi + bounds.delta
    margin = data + lifted.roundoff(H.n, hi)
    closed = "structure of the lifted quadratic learner: lam / (c + w_e s_min(T_d)^2)"
    if lo - margin > 1 or hi + margin < 1 or hi - lo <= 1e-12 * max(hi, 1e-300) or \
            (bounds.delta == 0 and hi - lo <= WIDE_BOUND):
        sigma = lifted.Criterion(0.5 * (lo + hi), 0.5 * (hi - lo) + margin, closed)
    else:
        cg = getattr(bounds, "solver_error", None)
        # each block product through conjugate gradients costs some 20 FFT products: fewer blocks
        sigma = lifted.sigma_block_lanczos(H, lo, hi, extra=data, iterations=5 if cg is None else 1)
        if cg is not None:          # F^-1 by conjugate gradients: each product's relative error
            sigma.bound += cg()
    result.set("sigma", sigma)
    result.notes.append(bounds.note)
    if bounds.delta == 0:
        rho = lifted.Criterion(sigma.value, sigma.bound, "rho = sigma (against its own model H = lam F^-1 is symmetric)")
    else:
        rho = lifted.Criterion(None, np.inf, "bounded (Bauer-Fike: rho <= sigma(lam F^-1) + ||A_e D||)",
                               upper=bounds.hi + bounds.delta + margin)
    result.set("rho", rho)


def _fixed_point(H, b: np.ndarray, tol: float = 1e-10, restart: int = 40, cycles: int = 3):
    """u = H u + b by restarted GMRES on (I - H) u = b (products only), or None.

    Up to ``cycles`` cycles of min(m, ``restart``) Arnoldi steps (Gram-Schmidt twice per step); the answer
    is accepted on its true residual, ||b - (I - H) u|| <= ``tol`` ||b||, recomputed from H's products,
    never on the recursion's estimate of it.  NumPy only: importing scipy.sparse.linalg for its gmres
    (with scipy.linalg) costs more than a short analysis' products."""
    b = np.asarray(b, dtype=float)
    m = H.n

    def residual(u):
        return b - (u - np.asarray(H.matvec(u), dtype=float))

    target = tol * float(np.linalg.norm(b))
    u = np.zeros(m)
    if target == 0:
        return u
    steps = min(m, restart)
    for _ in range(cycles):
        r = residual(u)
        r_norm = float(np.linalg.norm(r))
        if r_norm <= target:
            return u
        V = np.zeros((steps + 1, m))
        Hess = np.zeros((steps + 1, steps))
        V[0] = r / r_norm
        rhs = np.zeros(steps + 1)
        rhs[0] = r_norm
        k, y = 0, np.zeros(0)
        for j in range(steps):
            w = V[j] - np.asarray(H.matvec(V[j]), dtype=float)
            for _ in range(2):
                h = V[:j + 1] @ w
                w -= V[:j + 1].T @ h
                Hess[:j + 1, j] += h
            Hess[j + 1, j] = np.linalg.norm(w)
            k = j + 1
            y = np.linalg.lstsq(Hess[:k + 1, :k], rhs[:k + 1], rcond=None)[0]
            if Hess[j + 1, j] == 0 or np.linalg.norm(Hess[:k + 1, :k] @ y - rhs[:k + 1]) <= 0.5 * target:
                break
            V[j + 1] = w / Hess[j + 1, j]
        u = u + V[:k].T @ y
    return u if float(np.linalg.norm(residual(u))) <= target else None


class Progress:
    """Progress of a long analysis on stderr: silent for its first ``after`` seconds, then one line
    rewritten in place, cleared at the end (nothing reaches stdout or --json).

    Each call names the step now running; a daemon thread rewrites the line every ``tick`` seconds
    with the time so far, so a step that runs long by itself (building a lifted learner's factors,
    a slow FMU trial) still shows that the analysis is alive."""

    def __init__(self, stream=None, after: float = 2.0, tick: float = 0.5):
        import sys
        import threading
        import time

        self.stream = stream if stream is not None else sys.stderr
        self.after, self.clock = after, time.perf_counter
        self.started, self.shown, self.what = self.clock(), False, "starting"
        self._lock, self._done = threading.Lock(), threading.Event()
        self._thread = threading.Thread(target=self._ticks, args=(tick,), daemon=True)
        self._thread.start()

    def _ticks(self, tick: float) -> None:
        while not self._done.wait(tick):
            self._show()

    def _show(self) -> None:
        with self._lock:
            elapsed = self.clock() - self.started
            if elapsed < self.after or self._done.is_set():
                return
            self.stream.write(f"\rcosim analyze: {self.what} ({elapsed:.0f} s)\033[K")
            self.stream.flush()
            self.shown = True

    def __call__(self, what: str) -> None:
        self.what = what
        self._show()

    def close(self) -> None:
        self._done.set()
        self._thread.join(timeout=1.0)
        with self._lock:
            if self.shown:
                self.stream.write("\r\033[K")
                self.stream.flush()
                self.shown = False


def analyze_recipe(recipe, n_freq: int = 4096, progress=None) -> dict:
    """Analyse a recipe's design per channel against the plant FMU (its impulse response around the
    operating input) and, when the recipe has a [model], against the nominal model.

    ``progress``, when given, is called with a short description of each step (:class:`Progress`)."""
    from .identify import impulse_response
    from .lifted import EPS, frequency_grid_response
    from .loop import operating_input, prepare

    say = progress or (lambda what: None)
    say("preparing the learner")
    prepared = prepare(recipe)
    plant, learner, r = prepared.plant, prepared.learner, prepared.reference
    n, channels = r.shape
    w = np.linspace(np.pi / n_freq, np.pi, n_freq)
    try:
        from .budget import check_memory

        # the largest arrays: the Lanczos basis (two sets of up to 161 vectors of N) and, at small N, dense maps
        check_memory(8.0 * (2 * 161 * n + (3 * n * n if n <= 2 * DENSE_LIMIT else 0)),
                     f"cosim analyze's Lanczos basis for N = {n} samples", f"{recipe.path}: [reference]")
        base = np.tile(operating_input(recipe, r), (n, 1))
        zero_ilc = r if recipe.plant.ilc_enters == "reference" else np.zeros_like(r)
        say("the trial with u = 0")
        zero_trial = plant.run_trial(zero_ilc)
        measured = zero_trial.measured
        e_bar = r - measured    # a system on a connection takes r at its inputs (prepare)
        feed = getattr(plant, "use_reference", None)
        if feed is not None:   # identified around the held start, as prepare's [model] experiments and r(0) are
            feed(np.repeat(r[:1], n, axis=0))
        report = {"recipe": str(recipe.path), "plant": plant.label, "learner": recipe.learner.kind, "samples": n,
                  "channels": [], "predicted_variance": predicted_variance(learner, recipe.disturbance, plant.step),
                  "verdicts": VERDICTS}
        if recipe.learner.kind in JACOBIAN_LEARNERS:
            say("the lifted Jacobian")
            report["channels"] = [analyze_jacobian(learner, plant, base, r)]
            return report
        y_scale = float(np.max(np.abs(measured))) + float(np.max(np.abs(base))) if n else 0.0
        from .lifted import single_blas_thread

        base_trial = None
        with single_blas_thread():    # small products from here on: OpenBLAS's threads only spin
            for c in range(channels):
                amplitude = 1e-3 * max(1e-6, float(np.max(np.abs(r[:, c]))))
                say(f"channel {c + 1} of {channels}: the plant's impulse response")
                # at sample 1, not 0: some plants start at rest at their first input (robot_joints)
                if base_trial is None:    # the unexcited trial, the same for every channel's impulse
                    base_trial = plant.run_trial(base)
                if getattr(learner, "estimate_inputs", None) is not None:
                    report["channels"].append(analyze_estimate(learner, plant, base, base_trial, zero_trial, amplitude,
                                                               c, channels, w, n_freq, say))
                    continue
                g = _impulse_response(plant, base, base_trial.measured, amplitude, c)
                # g is a difference of two trials over the impulse: each output carries rounding eps |y|
                g_error = 4.0 * EPS * max(y_scale, float(np.max(np.abs(g))) * amplitude) / amplitude
                maps = None
                if getattr(learner, "analysis_equivalent", None) is None and getattr(learner, "in_trial", None) is None:
                    try:
                        maps = learner_maps(learner, c, n, channels)    # the same for plant and model
                    except TypeError:
                        maps = None
                say(f"channel {c + 1} of {channels}: against the plant")
                entries = [analyze(learner, g, e_bar[:, c], c, channels, "plant (impulse response from the FMU)",
                                   frequency_grid_response(g, n_freq), w, g_error=g_error, maps=maps).as_dict()]
                model = prepared.problem.model
                if model is not None:
                    say(f"channel {c + 1} of {channels}: against the model")
                    gm = model[c].markov(n)
                    response = _frequency_response(model[c])
                    entries.append(analyze(learner, gm, e_bar[:, c], c, channels, "nominal model ([model])",
                                           response(w), w, T_at=response, maps=maps).as_dict())
                report["channels"].append(entries)
    finally:
        close_model = getattr(prepared.problem.model, "close", None)
        if close_model is not None:
            close_model()
        plant.close()
    return report


def _impulse_response(plant, base: np.ndarray, base_measured: np.ndarray, amplitude: float, channel: int):
    """cosim.identify.impulse_response(plant, N, amplitude, channel, base, at=1)[:, channel] with the
    unexcited trial given (it is the same trial for every channel: run once, not once per channel)."""
    n = base.shape[0]
    excited = np.array(base, dtype=float)
    excited[1, channel] += amplitude
    dy = (plant.run_trial(excited).measured - base_measured) / amplitude
    g = np.zeros(n)
    g[:n - 1] = dy[1:, channel]
    return g


def _impulse_trial(plant, base: np.ndarray, amplitude: float, channel: int):
    """The trial of ``base`` with an impulse of ``amplitude`` at sample 1 on input ``channel``."""
    excited = np.array(base, dtype=float)
    excited[1, channel] += amplitude
    return plant.run_trial(excited)


def trial_signal(trial, name: str, channel: int = 0) -> np.ndarray:
    """One signal of a trial, (N,): ``"measured"`` and ``"controlled"`` this channel's, else an output by name."""
    if name == "measured":
        return np.asarray(trial.measured, dtype=float)[:, channel]
    if name == "controlled":
        return np.asarray(trial.controlled, dtype=float)[:, channel]
    outputs = getattr(trial, "outputs", None) or {}
    if name not in outputs:
        from .errors import CosimError

        raise CosimError(f"[plant] cosim analyze: the learner needs the output '{name}' but the trial has "
                         f"{', '.join(sorted(outputs)) or 'none'}")
    return np.asarray(outputs[name], dtype=float)


def with_signals(trial, signals: dict, channel: int = 0):
    """``trial`` with the named signals (:func:`trial_signal`'s names) replaced, a cosim.fmu.trial.Trial."""
    import dataclasses

    measured = np.array(trial.measured, dtype=float)
    controlled = np.array(trial.controlled, dtype=float)
    outputs = dict(getattr(trial, "outputs", None) or {})
    for name, value in signals.items():
        if name == "measured":
            measured[:, channel] = value
        elif name == "controlled":
            controlled[:, channel] = value
        else:
            outputs[name] = np.asarray(value, dtype=float)
    return dataclasses.replace(trial, measured=measured, controlled=controlled, outputs=outputs)


def estimate_maps(learner, channel: int, n: int):
    """A_u = Q and A_eps = Q L of the estimate learner's u_{k+1} = Q (u_k + L eps_k), eps = r - zhat, as
    :class:`cosim.lifted.LinearMap` (its own zero-phase Q and stable inverse or lead, with transposes)."""
    from . import lifted

    p, op = learner.params, learner.L
    Q = lifted.identity(n) if p.q_cutoff is None else lifted.zero_phase(n, p.q_order, p.q_cutoff)
    inner = lifted.shift_ahead(n, op.delta[channel]) if op.kind == "lead" else \
        lifted.stable_inverse(n, op.inverses[channel])
    return Q, Q @ inner.scaled(op.kappa[channel])


def estimate_reproduces(learner, A_u, A_e, m_zhat: np.ndarray, responses: dict, trial, channel: int,
                        n_channels: int) -> bool:
    """Whether A_u u - A_e (M u), M the lower-triangular Toeplitz map of ``m_zhat`` (u -> zhat), is the
    learner's own update on a synthetic trial: ``trial`` (u = 0) with each signal s moved by G_s u (G_s
    the Toeplitz map of ``responses[s]``, as a linear plant moves it), u random; to 1e-9 sqrt(N) of the
    update's scale.  It checks the maps and that zhat is the linear, from-rest function of the
    signals that M assumes, on the update that runs."""
    from .lifted import LowerToeplitz

    n = len(m_zhat)
    zero = np.zeros((n, n_channels))
    offset = learner.update(0, zero, zero, trial)[:, channel]
    u = zero.copy()
    u[:, channel] = np.random.default_rng(0).standard_normal(n)
    moved = {s: trial_signal(trial, s, channel) + LowerToeplitz(g).matvec(u[:, channel]) for s, g in responses.items()}
    probed = learner.update(0, u, zero, with_signals(trial, moved, channel))[:, channel] - offset
    ours = A_u.matvec(u[:, channel]) - A_e.matvec(LowerToeplitz(m_zhat).matvec(u[:, channel]))
    scale = max(np.max(np.abs(probed)), np.max(np.abs(ours)), 1e-300)
    return bool(np.all(np.isfinite(ours)) and np.max(np.abs(ours - probed)) <= 1e-9 * scale * np.sqrt(n))


def analyze_estimate(learner, plant, base: np.ndarray, base_trial, zero_trial, amplitude: float, channel: int,
                     n_channels: int, w: np.ndarray, n_freq: int, say=lambda what: None,
                     dense_limit: int = DENSE_LIMIT) -> list[dict]:
    """The estimate learner (cosim.learners.estimate, cases A-D), Lemma 1: u_{k+1} = H u_k + H_r r with
    H = Q (I - L M), M the map from u to zhat (A: T_uy; B: T_yz T_uy; C: the observer on the responses
    of ū, y and z''; D: T_uz).  Against the plant M's Markov parameters are the learner's own estimate
    (``estimate_from``) of the FMU's impulse responses of the signals it reads (y, z, ū, z'': all from
    the one impulse trial and the unexcited one); against its nominal model, of the nominal loop's.
    The maps A_u = Q, A_eps = Q L are checked against the learner's update on a synthetic trial
    (:func:`estimate_reproduces`) before they are used."""
    from . import lifted

    n = base.shape[0]
    names = learner.estimate_inputs()
    excited = _impulse_trial(plant, base, amplitude, channel)
    responses, errors = {}, {}
    for s in names:
        g = np.zeros(n)
        g[:n - 1] = ((trial_signal(excited, s, channel) - trial_signal(base_trial, s, channel)) / amplitude)[1:]
        responses[s] = g
        scale = float(np.max(np.abs(trial_signal(zero_trial, s, channel)))) + \
            float(np.max(np.abs(trial_signal(base_trial, s, channel))))
        # a difference of two trials over the impulse: each output carries rounding eps |s|
        errors[s] = 4.0 * lifted.EPS * max(scale, float(np.max(np.abs(g))) * amplitude) / amplitude
    m_zhat = learner.estimate_from(responses)
    # the error of M's Markov parameters: each signal's through its filter to zhat (its 1-norm)
    m_error = 0.0
    for s in names:
        pulse = {t: np.zeros(n) for t in names}
        pulse[s][0] = 1.0
        m_error += float(np.sum(np.abs(learner.estimate_from(pulse)))) * errors[s]
    r = learner.problem.reference[:, channel]
    eps_bar = r - learner.estimate(zero_trial)
    g_z = np.zeros(n)
    g_z[:n - 1] = ((trial_signal(excited, "controlled", channel) - trial_signal(base_trial, "controlled", channel))
                   / amplitude)[1:]
    ez_bar = r - trial_signal(zero_trial, "controlled", channel)
    A_u, A_e = estimate_maps(learner, channel, n)
    used = ", ".join({"measured": "y", "controlled": "z"}.get(s, s) for s in names)
    if not estimate_reproduces(learner, A_u, A_e, m_zhat, responses, zero_trial, channel, n_channels):
        entry = ChannelAnalysis(channel=channel, against="plant", map="Q(I - L M)")
        entry.notes.append("the structured maps Q, Q L of this estimate learner do not reproduce its update on a "
                           "synthetic trial: not analysed")
        return [entry.as_dict()]
    maps = (A_u, A_e, "structured")
    from .filters import _polynomials

    model = learner.nominal_estimate()
    zeros = np.roots(_polynomials(model)[0])
    zeros = zeros[np.abs(zeros) > 1.0]
    case = learner.params.case
    note = {"A": "M = T_uy (zhat = y)", "B": "M = T_yz T_uy (zhat = T_yz y)",
            "C": "M = the observer on the responses of ū, y and z'' to u", "D": "M = T_uz (zhat = z)"}[case]
    say(f"channel {channel + 1} of {n_channels}: against the plant")
    entry = analyze(learner, m_zhat, eps_bar, channel, n_channels,
                    f"plant (M: u -> zhat from the FMU's impulse responses of {used})",
                    lifted.frequency_grid_response(m_zhat, n_freq), w, g_error=m_error, maps=maps,
                    controlled=(g_z, ez_bar), zeros=zeros, dense_limit=dense_limit)
    entry.map = entry.map.replace("I - L T", "I - L M")
    entry.notes.insert(0, f"Lemma 1: H = Q(I - L M), {note}; the error is eps = r - zhat")
    entries = [entry.as_dict()]
    say(f"channel {channel + 1} of {n_channels}: against the model")
    nominal = {s: learner.model.siso(learner.nominal_output(s)).markov(n) for s in names}
    m_nominal = learner.estimate_from(nominal)
    response = _frequency_response(model)
    entry = analyze(learner, m_nominal, eps_bar, channel, n_channels,
                    "nominal model (the learner's own, cosim.models.two_mass_closed_loop)", response(w), w,
                    T_at=response, maps=maps, controlled=(learner.model.T_uz.markov(n), ez_bar), zeros=zeros,
                    dense_limit=dense_limit)
    entry.map = entry.map.replace("I - L T", "I - L M")
    entry.notes.insert(0, f"Lemma 1: H = Q(I - L M), {note}; the error is eps = r - zhat")
    entries.append(entry.as_dict())
    return entries


def _frequency_response(model):
    """w -> T(e^{iw}) of a nominal model (:func:`cosim.lifted.model_response`)."""
    from .lifted import model_response

    return lambda w: model_response(model, w)


def _dense_criteria(entry: ChannelAnalysis, M: np.ndarray) -> None:
    """sigma and rho of a small dense map, with their bounds (:mod:`cosim.lifted`)."""
    from .lifted import rho_dense, sigma_dense

    sigma = sigma_dense(M)
    entry.set("sigma", sigma)
    entry.set("rho", rho_dense(M, sigma.value))
    entry.samples = M.shape[0]


#: learners analysed on the lifted Jacobian of their model, all channels at once (:func:`analyze_jacobian`)
JACOBIAN_LEARNERS = ("gradient", "gauss_newton", "basis")

#: the largest N x channels whose lifted maps :func:`analyze_jacobian` forms (an FMU model's Jacobian
#: costs 2 N x channels model trials, and the SVD O((N c)^3))
JACOBIAN_LIMIT = 2000


def _lifted_plant(plant, base: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The plant's lifted map (N c x N c, channel blocks) from its impulse responses at sample 1 around
    ``base``, every input to every measured output (time-invariant: a Toeplitz block per pair)."""
    from scipy.linalg import toeplitz

    from .identify import impulse_response

    n, c = r.shape
    T = np.zeros((n * c, n * c))
    for j in range(c):
        amplitude = 1e-3 * max(1e-6, float(np.max(np.abs(r[:, j]))))
        g = impulse_response(plant, n, amplitude, channel=j, base_input=base, at=1)
        for i in range(c):
            T[i * n:(i + 1) * n, j * n:(j + 1) * n] = toeplitz(g[:, i], np.zeros(n))
    return T


def _analyze_basis(learner, plant, base: np.ndarray, r: np.ndarray) -> list[dict]:
    """The basis learner's parameter map I - K_theta G_p, with G = H Psi from the model's H v products and
    G_p = T Psi from the plant's impulse responses (FFT convolution): no N x N matrix, any N."""
    from .identify import impulse_response
    from .lifted import LowerToeplitz    # numpy's FFT: importing scipy.signal costs more than this analysis

    n, c = r.shape
    p, psi = learner.params, learner.psi
    m = psi.shape[1]
    model = learner.model
    model.linearize(learner.initial_input())
    G = np.column_stack([model.jvp(psi[:, i].reshape((n, c), order="F")).ravel(order="F") for i in range(m)])
    Gp = np.zeros_like(G)
    for j in range(c):
        amplitude = 1e-3 * max(1e-6, float(np.max(np.abs(r[:, j]))))
        g = impulse_response(plant, n, amplitude, channel=j, base_input=base, at=1)
        for i in range(c):
            Gp[i * n:(i + 1) * n, :] += LowerToeplitz(g[:, i]).matvec(psi[j * n:(j + 1) * n, :])
    K = np.linalg.solve(p.w_e * G.T @ G + p.rho * np.eye(m), p.w_e * G.T)
    results = []
    for against, Gx in (("plant (impulse responses from the FMU), all channels at once", Gp),
                        ("model ([model], its H v on each basis function at u_0), all channels at once", G)):
        M = np.eye(m) - K @ Gx
        entry = ChannelAnalysis(channel=0, against=against, map="I - K_theta T Psi")
        _dense_criteria(entry, M)
        entry.notes.append(f"the parameter map theta_k+1 - theta* = (I - K_theta T Psi)(theta_k - theta*) of {m} basis "
                           "function(s), K_theta = (w_e G'G + rho I)^-1 w_e G', G = H Psi")
        results.append(entry.as_dict())
    return results


def analyze_jacobian(learner, plant, base: np.ndarray, r: np.ndarray) -> list[dict]:
    """gradient, gauss_newton and basis, against the plant (its lifted impulse responses) and against
    their own model (its lifted Jacobian at u_0: T for a linear model, 2 N c model trials for an FMU).

    gradient: u_{k+1} = (I - beta H'T) u_k + ..., gauss_newton: (A_u - K T) with K = (w_e H'H + (rho +
    w_u) I)^-1 w_e H' and A_u = I - (..)^-1 w_u, both on the inputs the update can move (the range of
    H', from its SVD; the rest keeps its value, e.g. the last samples behind a delay), for N x channels
    up to :data:`JACOBIAN_LIMIT`; against the model, the gradient's number is the contraction
    max |1 - beta s_i^2| of I - beta H'H.  basis (any N, :func:`_analyze_basis`): the parameter map
    I - K_theta T Psi, K_theta = (w_e G'G + rho I)^-1 w_e G', G = H Psi (the projected norm-optimal
    condition)."""
    n, c = r.shape
    kind = learner.name
    results = []
    if kind == "basis":
        return _analyze_basis(learner, plant, base, r)
    if n * c > JACOBIAN_LIMIT:
        entry = ChannelAnalysis(channel=0, against="plant and the model, all channels at once")
        entry.notes.append(f"N x channels = {n * c} > {JACOBIAN_LIMIT}: the lifted maps were not formed (an FMU "
                           "model's Jacobian alone takes 2 N x channels model trials); run it and watch the error")
        return [entry.as_dict()]
    model = learner.model
    u0 = learner.initial_input()
    model.linearize(u0)
    H = model.lifted(n)
    T = _lifted_plant(plant, base, r)
    p = learner.params
    _, S, Vt = np.linalg.svd(H)
    keep = S > 1e-9 * S[0]
    V = Vt[keep].T
    if kind == "gauss_newton":
        inverse = np.linalg.inv(p.w_e * H.T @ H + (p.rho + p.w_u) * np.eye(n * c))
    for against, Tp in (("plant (impulse responses from the FMU), all channels at once", T),
                        ("model ([model], its Jacobian at u_0), all channels at once", H)):
        entry = ChannelAnalysis(channel=0, against=against,
                                map="I - beta H'T" if kind == "gradient" else "A_u - K T")
        if kind == "gradient":
            M = np.eye(n * c) - p.beta * H.T @ Tp
            if Tp is H:
                entry.notes.append(f"contraction of I - beta H'H: max |1 - beta s_i^2| = "
                                   f"{float(np.max(np.abs(1 - p.beta * S[keep] ** 2))):.6g}")
        else:
            M = np.eye(n * c) - p.w_u * inverse - inverse @ (p.w_e * H.T) @ Tp
        M = V.T @ M @ V
        if not keep.all():
            entry.notes.append(f"on the {int(keep.sum())} input directions H' reaches ({int((~keep).sum())} keep "
                               "their value)")
        _dense_criteria(entry, M)
        results.append(entry.as_dict())
    return results


def format_report(report: dict) -> str:
    """The report as text: each criterion with its value, its rounding bound and whether it is met,
    not met or at the limit (within its bound of 1); the verdict with the criteria that gave it."""
    lines = [f"{report['recipe']}: learner '{report['learner']}' on {report['plant']}, N = {report['samples']}"]
    rows = [("rho", "spectral radius rho({})", "stable (Theorem 1, this N)"),
            ("sigma", "max singular value of {}", "monotone (Theorem 2, this N)"),
            ("frequency", "sup_w |Q| |1 - L T|", "monotone as N -> infinity (condition (11))")]
    for c, entries in enumerate(report["channels"]):
        for entry in entries:
            lines.append(f"  channel {c}, against the {entry['against']}:")
            criteria = entry.get("criteria", {})
            for key, label, meaning in rows:
                label = label.format(entry.get("map", "Q(I - L T)"))
                if key == "frequency" and "L M" in entry.get("map", ""):
                    label = "sup_w |Q| |1 - L M|"
                criterion = criteria.get(key)
                if criterion is None:
                    continue
                status = criterion["status"] or "not determined"
                if criterion["value"] is None and criterion.get("upper") is not None:
                    powers = criterion["method"].startswith("bounded by ||H^")    # lifted.rho_power_bound
                    by = criterion["method"].split(" (")[0].removeprefix("bounded by ") if powers else "rho <= sigma"
                    value = f"<= {criterion['upper']:.6g} ({by})"
                elif criterion["value"] is None:
                    value = "not computed"
                else:
                    value = f"{criterion['value']:.10g} +- {criterion['bound']:.1e}"
                lines.append(f"    {label:36s} {value:30s} {status}: {meaning} needs < 1")
            if entry.get("asymptotic_rms") is not None:
                lines.append(f"    {'predicted asymptotic error, RMS':36s} {entry['asymptotic_rms']:.6g}")
            if entry.get("asymptotic_controlled_rms") is not None:
                lines.append(f"    {'predicted asymptotic r - z, RMS':36s} {entry['asymptotic_controlled_rms']:.6g}")
            if entry["kappa_monotone"] is not None:
                for label, bound in (("kappa for stability (Theorem 1)", entry["kappa_stable"]),
                                     ("kappa for monotone convergence (11)", entry["kappa_monotone"])):
                    text = ("no closed form" if bound is None else "none" if bound == 0
                            else f"0 < kappa < {bound:.6g}")
                    lines.append(f"    {label:36s} {text}")
            for note in entry["notes"]:
                lines.append(f"    note: {note}")
            because = entry.get("because")
            lines.append(f"    verdict: {entry['verdict']}" + (f" ({because})" if because else ""))
    variance = report.get("predicted_variance")
    if variance:
        lines.append(f"  converged variance of the controlled error, Butcher et al. eq. {variance['equation']} "
                     f"(perfect model): {variance['value']:.6g}")
    return "\n".join(lines)


def stationary_variance(spec, step: float) -> float:
    """Variance of a disturbance after its shaping filter (white: the variance itself)."""
    if spec is None or spec.variance == 0:
        return 0.0
    if spec.filter == "none":
        return spec.variance
    from scipy import signal

    sos = signal.butter(spec.order, spec.cutoff_hz / (0.5 / step), btype=spec.filter[:-4], output="sos")
    impulse = np.zeros(1 << 14)
    impulse[0] = 1.0
    return float(spec.variance * np.sum(signal.sosfilt(sos, impulse) ** 2))


def predicted_variance(learner, disturbance, step: float) -> dict | None:
    """Butcher et al.'s converged variance of the controlled error, where a closed form exists.

    All assume a perfect model (Delta = 0) and L' = kappa G^-1 (``l = "inverse"``): eq. (37) (and (34)
    for kappa = 1) for the standard law, (41)/(44) for forgetting with kappa = 1, (49) for the
    decreasing gain, (53) for the filtered law (numerically, from |Q| and the disturbance spectra).
    Returns None where the papers give no closed form."""
    params = getattr(learner, "params", None)
    kind = getattr(learner, "name", "")
    if params is None or getattr(params, "l", None) != "inverse" or disturbance is None:
        return None
    kappa = params.kappa if not isinstance(params.kappa, tuple) else None
    if kappa is None:
        return None
    d2 = stationary_variance(disturbance.load, step) + 0.0
    n2 = stationary_variance(disturbance.measurement, step)
    if disturbance.repeating is not None and disturbance.repeating.variance:
        return None
    if kind in ("forgetting", "decreasing_gain") and (params.q_cutoff is not None or getattr(params, "k0", 0)):
        return None       # the closed forms are for Q = 1 and the paper's gain 1/(k + 1) from k = 0
    if kind == "forgetting" and params.alpha == 0:
        b = kappa
        return {"value": 2 / (2 - b) * d2 + b / (2 - b) * n2, "equation": "(37)" if b != 1 else "(34)"}
    if kind == "forgetting" and kappa == 1:
        a = params.alpha
        if params.variant == "input":
            return {"value": d2 + (d2 + n2) / (1 - a * a), "equation": "(41)"}
        return {"value": d2 + (1 - a) ** 2 * (d2 + n2), "equation": "(44)"}
    if kind == "decreasing_gain" and kappa == 1:
        return {"value": d2, "equation": "(49), as k -> infinity"}
    if kind == "filtered" and kappa == 1:
        from scipy import signal

        from .learners import q_response

        w = np.linspace(0, np.pi, 8192)
        Q2 = q_response(params.q_cutoff, params.q_order, w) ** 2

        def filtered(spec):
            if spec is None or spec.variance == 0:
                return 0.0
            shape = np.ones_like(w)
            if spec.filter != "none":
                sos = signal.butter(spec.order, spec.cutoff_hz / (0.5 / step), btype=spec.filter[:-4], output="sos")
                shape = np.abs(signal.sosfreqz(sos, worN=w)[1]) ** 2
            return float(spec.variance * np.trapezoid(Q2 * shape, w) / np.pi)

        return {"value": d2 + filtered(disturbance.load) + filtered(disturbance.measurement), "equation": "(53)"}
    return None
