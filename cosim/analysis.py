"""Will a design converge?  Theorems 1-2 and condition (11) of Norrlöf & Gunnarsson, per channel.

Every built-in learner is linear in (u_k, e_k): ``u_{k+1} = A_u u_k + A_e e_k`` — or is analysed through
the linear learner its ``analysis_equivalent`` gives (``constrained``: its unconstrained QP, the limit
that bounds can only slow; ``model_free``: the gradient step its experiments estimate, one iteration
being three trials).  With the plant's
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

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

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
    map: str = "Q(I - L T)"                 # the iteration map rho and sigma are of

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
                                             "kappa_monotone", "asymptotic_rms", "notes", "map")}
        out["verdict"] = self.verdict
        return out


def linear_maps(learner, channel: int, n: int, n_channels: int) -> tuple[np.ndarray, np.ndarray]:
    """A_u and A_e of ``u_{k+1} = A_u u_k + A_e e_k`` for one channel.

    A learner whose update is a dense lifted operator (``quadratic``, ``noilc``) exposes it as
    ``learner.linear_maps(channel)``: probing it with 2N unit vectors would cost 2N O(N^2) updates
    (minutes at N = 1601).  Those maps are used only after they reproduce ``learner.update`` on a
    random (u, e) pair, so the analysis stays of the code that runs; any other learner (or one whose
    maps disagree with its update) is probed unit vector by unit vector.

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
    zero = np.zeros((n, n_channels))
    offset = learner.update(0, zero, zero, None)[:, channel]
    exposed = getattr(learner, "linear_maps", None)
    if exposed is not None:
        A_u, A_e = exposed(channel)
        rng = np.random.default_rng(0)
        u, e = zero.copy(), zero.copy()
        u[:, channel], e[:, channel] = rng.standard_normal((2, n))
        probed = learner.update(0, u, e, None)[:, channel] - offset
        scale = np.max(np.abs(probed)) + np.max(np.abs(A_u)) + np.max(np.abs(A_e))
        if A_u.shape == A_e.shape == (n, n) and np.max(np.abs(A_u @ u[:, channel] + A_e @ e[:, channel] - probed)) \
                <= 1e-9 * max(scale, 1e-300) * np.sqrt(n):
            return A_u, A_e
    return probe_maps(learner, channel, n, n_channels)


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
    """rho(H) on the reachable inputs without forming H: ARPACK on v -> A_u v - A_e T v, each product one
    learner update and one FFT convolution (O(N log N))."""
    from scipy.signal import fftconvolve
    from scipy.sparse.linalg import LinearOperator, eigs

    n = len(T_markov)
    d = plant_delay(T_markov)
    m = n - d
    zero = np.zeros((n, n_channels))
    offset = learner.update(0, zero, zero, None)[:, channel]

    def matvec(v):
        u = zero.copy()
        u[:m, channel] = np.real(np.ravel(v))
        y = fftconvolve(T_markov, u[:, channel])[:n]       # T u, the output d samples later
        e = zero.copy()
        e[:, channel] = -y
        return (learner.update(0, u, e, None)[:, channel] - offset)[:m]

    values = eigs(LinearOperator((m, m), matvec=matvec, dtype=float), k=1, which="LM", return_eigenvectors=False,
                  maxiter=2000, tol=1e-8)
    return float(np.max(np.abs(values)))


def analyze(learner, T_markov: np.ndarray, e_bar: np.ndarray, channel: int, n_channels: int, against: str,
            T_freq=None, w=None, dense_limit: int = DENSE_LIMIT) -> ChannelAnalysis:
    """Analyse one channel of ``learner`` against a plant with Markov parameters ``T_markov`` (N,)."""
    from scipy.linalg import toeplitz

    n = len(T_markov)
    result = ChannelAnalysis(channel=channel, against=against)
    equivalent = getattr(learner, "analysis_equivalent", None)
    if equivalent is not None:   # a learner analysed through a linear stand-in (see cosim.learners)
        learner, note = equivalent(T_markov, T_freq)
        result.notes.append(note)
    if hasattr(learner, "frequency_response") and T_freq is not None:
        Q, L = learner.frequency_response(channel, w)
        result.frequency = float(np.max(np.abs(Q * (1 - L * T_freq))))
        lead = getattr(learner, "lead", lambda ch: None)(channel)
        if lead is not None:
            result.kappa_stable, result.kappa_monotone = lead_kappa_bounds(T_markov, lead, T_freq, w)
    if getattr(learner, "in_trial", None) is not None and hasattr(learner, "lifted_equivalent"):
        learner = learner.lifted_equivalent()
        result.notes.append("analysed through its lifted equivalent (noilc with the same weights)")
    if n > dense_limit:
        from scipy.sparse.linalg import ArpackError, ArpackNoConvergence

        try:
            result.rho = spectral_radius_matrix_free(learner, T_markov, channel, n_channels)
            result.notes.append(f"N = {n} > {dense_limit}: rho by Arnoldi iteration on H applied matrix-free (FFT "
                                "convolution for T); sigma and the asymptotic error need the dense matrices and "
                                "were skipped")
        except ArpackNoConvergence:
            result.notes.append(f"N = {n} > {dense_limit}: Arnoldi iteration found no dominant eigenvalue (H is far "
                                "from normal, e.g. a Toeplitz Jordan block); the frequency condition stands alone")
        except ArpackError as exc:   # e.g. H's entries near 1e300 overflow the factorization
            result.notes.append(f"N = {n} > {dense_limit}: Arnoldi iteration failed ({str(exc).split('.')[0]}); the "
                                "frequency condition stands alone")
        except TypeError:
            result.notes.append("this learner needs the trial itself (e.g. estimate-based): not analysed here")
        return result
    try:
        A_u, A_e = linear_maps(learner, channel, n, n_channels)
    except TypeError:
        result.notes.append("this learner needs the trial itself (e.g. estimate-based): not analysed here")
        return result
    # The last d inputs (d the plant's delay) never reach the output within the trial and the first d
    # errors never depend on u: as in the papers' lifted form, H acts on u(0..N-1-d) against
    # e(d..N-1), with g(d) on the diagonal of T.  (With Q = 1 this is exact: the excluded inputs
    # just keep their value; with a Q filter it neglects their feedback into the rest through Q.)
    d = plant_delay(T_markov)
    m = n - d
    T = toeplitz(T_markov[d:], np.zeros(m))
    H = A_u[:m, :m] - A_e[:m, d:] @ T
    if d:
        result.notes.append(f"plant delay d = {d}: analysed on u(0..N-1-d) against e(d..N-1)")
    result.rho = float(np.max(np.abs(scipy.linalg.eigvals(H, check_finite=False))))
    result.sigma = float(np.linalg.norm(H, 2))
    if result.rho < 1:
        u_inf = np.linalg.solve(np.eye(m) - H, A_e[:m, d:] @ e_bar[d:] + A_e[:m, :d] @ e_bar[:d])
        e_inf = np.concatenate([e_bar[:d], e_bar[d:] - T @ u_inf])
        result.asymptotic_rms = float(np.sqrt(np.mean(e_inf**2)))
    return result


def analyze_recipe(recipe, n_freq: int = 4096) -> dict:
    """Analyse a recipe's design per channel against the plant FMU (its impulse response around the
    operating input) and, when the recipe has a [model], against the nominal model."""
    from .identify import impulse_response
    from .loop import operating_input, prepare

    from .budget import check_memory

    prepared = prepare(recipe)
    plant, learner, r = prepared.plant, prepared.learner, prepared.reference
    n, channels = r.shape
    w = np.linspace(np.pi / n_freq, np.pi, n_freq)
    try:
        # the plant's frequency response is a (frequencies x N) complex product: refused before it is formed
        check_memory(2.0 * 16 * n_freq * n, f"cosim analyze's frequency response at {n_freq} frequencies x N = {n} "
                     "samples", f"{recipe.path}: [reference]")
        base = np.tile(operating_input(recipe, r), (n, 1))
        zero_ilc = r if recipe.plant.ilc_enters == "reference" else np.zeros_like(r)
        e_bar = r - plant.run_trial(zero_ilc).measured    # a system on a connection takes r at its inputs (prepare)
        feed = getattr(plant, "use_reference", None)
        if feed is not None:   # identified around the held start, as prepare's [model] experiments and r(0) are
            feed(np.repeat(r[:1], n, axis=0))
        report = {"recipe": str(recipe.path), "plant": plant.label, "learner": recipe.learner.kind, "samples": n,
                  "channels": [], "predicted_variance": predicted_variance(learner, recipe.disturbance, plant.step)}
        if recipe.learner.kind in JACOBIAN_LEARNERS:
            report["channels"] = [analyze_jacobian(learner, plant, base, r)]
            return report
        for c in range(channels):
            amplitude = 1e-3 * max(1e-6, float(np.max(np.abs(r[:, c]))))
            # at sample 1, not 0: some plants start at rest at their first input (robot_joints)
            g = impulse_response(plant, n, amplitude, channel=c, base_input=base, at=1)[:, c]
            T_freq = np.exp(-1j * np.outer(w, np.arange(n))) @ g
            entries = [analyze(learner, g, e_bar[:, c], c, channels, "plant (impulse response from the FMU)",
                               T_freq, w).as_dict()]
            model = prepared.problem.model
            if model is not None:
                gm = model[c].markov(n)
                entries.append(analyze(learner, gm, e_bar[:, c], c, channels, "nominal model ([model])",
                                       model[c].frequency_response(w), w).as_dict())
            report["channels"].append(entries)
    finally:
        close_model = getattr(prepared.problem.model, "close", None)
        if close_model is not None:
            close_model()
        plant.close()
    return report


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
    from scipy.signal import fftconvolve

    from .identify import impulse_response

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
            for col in range(m):
                Gp[i * n:(i + 1) * n, col] += fftconvolve(g[:, i], psi[j * n:(j + 1) * n, col])[:n]
    K = np.linalg.solve(p.w_e * G.T @ G + p.rho * np.eye(m), p.w_e * G.T)
    results = []
    for against, Gx in (("plant (impulse responses from the FMU), all channels at once", Gp),
                        ("model ([model], its H v on each basis function at u_0), all channels at once", G)):
        M = np.eye(m) - K @ Gx
        entry = ChannelAnalysis(channel=0, against=against, map="I - K_theta T Psi")
        entry.rho = float(np.max(np.abs(scipy.linalg.eigvals(M))))
        entry.sigma = float(np.linalg.norm(M, 2))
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
        entry.rho = float(np.max(np.abs(scipy.linalg.eigvals(M))))
        entry.sigma = float(np.linalg.norm(M, 2))
        results.append(entry.as_dict())
    return results


def format_report(report: dict) -> str:
    lines = [f"{report['recipe']}: learner '{report['learner']}' on {report['plant']}, N = {report['samples']}"]
    # each criterion is printed with whether this design meets it: a bare "< 1: monotone" after a
    # value of 1.05 reads as a pass
    rows = [("rho", "spectral radius rho({})", "stable (Theorem 1)", 1 - 1e-12),
            ("sigma", "max singular value of {}", "monotone (Theorem 2)", 1.0),
            ("frequency", "sup_w |Q| |1 - L T|", "monotone (condition (11))", 1.0),
            ("asymptotic_rms", "predicted asymptotic error, RMS", None, None)]
    for c, entries in enumerate(report["channels"]):
        for entry in entries:
            lines.append(f"  channel {c}, against the {entry['against']}:")
            for key, label, meaning, bound in rows:
                label = label.format(entry.get("map", "Q(I - L T)"))
                if entry[key] is None:
                    continue
                text = f"    {label:36s} {entry[key]:.6g}"
                if meaning is not None:
                    met = entry[key] < bound
                    text += f"  {'met' if met else 'not met'}: {meaning} needs < 1"
                lines.append(text)
            if entry["kappa_monotone"] is not None:
                for label, bound in (("kappa for stability (Theorem 1)", entry["kappa_stable"]),
                                     ("kappa for monotone convergence (11)", entry["kappa_monotone"])):
                    text = ("no closed form" if bound is None else "none" if bound == 0
                            else f"0 < kappa < {bound:.6g}")
                    lines.append(f"    {label:36s} {text}")
            for note in entry["notes"]:
                lines.append(f"    note: {note}")
            lines.append(f"    verdict: {entry['verdict']}")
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
