"""Lifted ILC operators applied by their structure, and the convergence criteria computed on them with
the rounding bound of each computation.

A trial of N samples makes every linear ILC element an N x N matrix, but none of them needs to be
formed: the plant's lifted map T is lower-triangular Toeplitz (an FFT convolution with its Markov
parameters, O(N log N)), a lead ``q^delta`` is a shift, a zero-phase Q is a forward and a backward
IIR pass (Toeplitz-plus-low-rank at the edges, O(N)), the stable inverse of a model a cascade of
causal and anti-causal filters.  Each :class:`LinearMap` here applies such a matrix and its
transpose; the iteration map H = A_u - A_e T of :mod:`cosim.analysis` is a composition of them.

On H the criteria are computed as

- rho of a lower-triangular H: its diagonal (every factor Toeplitz, so one entry read off serves);
- rho of any other H: dense eigenvalues where N is small, Arnoldi iteration otherwise; the bound
  multiplies the backward error by the eigenvalue's condition number (from its left eigenvector);
- sigma: dense SVD where N is small, Golub-Kahan-Lanczos bidiagonalization with full
  reorthogonalization otherwise (two products per step); the bound is the Ritz triplet's residual;
- the frequency condition: on the FFT grid, refined around its peaks (the bound is what the
  refinement moved it by).

Every bound also carries roundoff of the products, ``c N eps ||H||``.  :class:`Criterion` says
whether a value meets its threshold, fails it, or lies within its bound of it ("at the limit").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EPS = float(np.finfo(float).eps)

#: statuses of a criterion against its threshold
MET, NOT_MET, AT_LIMIT = "met", "not met", "at the limit"


@dataclass
class Criterion:
    """One computed criterion: its value, the bound of its computation and where it stands.

    ``upper``, when given, is a bound the true value cannot exceed (for rho: sigma plus its bound), so
    ``value`` may be None with only ``upper`` known."""

    value: float | None
    bound: float
    method: str
    threshold: float = 1.0
    upper: float | None = None

    @property
    def status(self) -> str | None:
        """met (below the threshold by more than the bound), not met (above by more), at the limit."""
        if self.upper is not None and self.upper < self.threshold:
            return MET                       # an upper bound (rho <= sigma + its bound) decides it
        if self.value is None:
            return None
        if not np.isfinite(self.value) or not np.isfinite(self.bound):
            return AT_LIMIT if not np.isfinite(self.bound) else (NOT_MET if self.value > 0 else MET)
        if self.value + self.bound < self.threshold:
            return MET
        if self.value - self.bound > self.threshold:
            return NOT_MET
        return AT_LIMIT

    def as_dict(self) -> dict:
        return {"value": self.value, "bound": self.bound, "status": self.status, "method": self.method,
                **({"upper": self.upper} if self.upper is not None else {})}


class LinearMap:
    """A real n x n matrix applied matrix-free: ``matvec``, ``rmatvec`` (its transpose; None if unknown)
    and ``upper``, its upper bandwidth when known (0: lower triangular; None: full or unknown).

    ``matvec`` and ``rmatvec`` take and return arrays of shape (n,) or (n, k) (k vectors at once)."""

    def __init__(self, n: int, matvec, rmatvec=None, upper: int | None = None, label: str = ""):
        self.n, self.matvec, self.rmatvec, self.upper, self.label = n, matvec, rmatvec, upper, label

    @property
    def T(self) -> LinearMap:
        if self.rmatvec is None:
            raise ValueError(f"{self.label or 'this map'}: its transpose is not known")
        return LinearMap(self.n, self.rmatvec, self.matvec, None, f"{self.label}'")

    def __matmul__(self, other: LinearMap) -> LinearMap:
        rmv = None if self.rmatvec is None or other.rmatvec is None else (lambda w: other.rmatvec(self.rmatvec(w)))
        upper = None if self.upper is None or other.upper is None else self.upper + other.upper
        return LinearMap(self.n, lambda v: self.matvec(other.matvec(v)), rmv, upper, f"{self.label} {other.label}")

    def scaled(self, c: float) -> LinearMap:
        rmv = None if self.rmatvec is None else (lambda w: c * self.rmatvec(w))
        return LinearMap(self.n, lambda v: c * self.matvec(v), rmv, self.upper, f"{c:g} {self.label}")

    def dense(self) -> np.ndarray:
        """The matrix itself (n products at once: only for small n)."""
        return np.asarray(self.matvec(np.eye(self.n)), dtype=float)


def identity(n: int) -> LinearMap:
    return LinearMap(n, lambda v: np.array(v, dtype=float), lambda w: np.array(w, dtype=float), 0, "I")


def dense_map(M: np.ndarray, label: str = "M") -> LinearMap:
    M = np.asarray(M, dtype=float)
    upper = 0 if not np.any(np.triu(M, 1)) else None
    return LinearMap(M.shape[0], lambda v: M @ v, lambda w: M.T @ w, upper, label)


def shift_ahead(n: int, delta: int) -> LinearMap:
    """``(q^delta e)(t) = e(t + delta)``, zero past the end (cosim.filters.shift_ahead); its transpose
    delays by delta."""
    def mv(v):
        out = np.zeros_like(np.asarray(v, dtype=float))
        if delta < n:
            out[:n - delta] = v[delta:]
        return out

    def rmv(w):
        out = np.zeros_like(np.asarray(w, dtype=float))
        if delta < n:
            out[delta:] = w[:n - delta]
        return out

    return LinearMap(n, mv, rmv, delta, f"q^{delta}")


def fast_length(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n (an FFT length pocketfft handles fast)."""
    best = 1 << max(0, (n - 1).bit_length())
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            length = p35 << max(0, (-(-n // p35) - 1).bit_length())
            best = min(best, length)
            p35 *= 3
        p5 *= 5
    return best


class LowerToeplitz:
    """The lower-triangular Toeplitz matrix of ``g`` (n,), applied by FFT convolution."""

    def __init__(self, g: np.ndarray):
        # numpy's FFT: scipy.fft's import (0.4 s, it pulls in scipy.special) would cost more than the products
        self.g = np.asarray(g, dtype=float)
        self.n = len(self.g)
        self.size = fast_length(2 * self.n)
        self.G = np.fft.rfft(self.g, self.size)
        self.norm1 = float(np.sum(np.abs(self.g)))      # >= its 2-norm: bounds the products' roundoff

    def matvec(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        G = self.G if v.ndim == 1 else self.G[:, None]
        return np.fft.irfft(np.fft.rfft(v, self.size, axis=0) * G, self.size, axis=0)[:self.n]

    def rmatvec(self, w: np.ndarray) -> np.ndarray:
        return self.matvec(np.asarray(w, dtype=float)[::-1])[::-1]

    def map(self, label: str = "T") -> LinearMap:
        return LinearMap(self.n, self.matvec, self.rmatvec, 0, label)


def zero_phase(n: int, order: int, cutoff: float, edges: str = "steady") -> LinearMap:
    """The zero-phase Butterworth Q of cosim.filters.zero_phase_lowpass and its transpose
    (cosim.filters.zero_phase_lowpass_transpose; reflected edges, "even" and "odd", have none here)."""
    from .filters import zero_phase_lowpass, zero_phase_lowpass_transpose

    rmv = None if edges not in ("steady", "zero") else \
        (lambda w: zero_phase_lowpass_transpose(w, order, cutoff, edges))
    return LinearMap(n, lambda v: zero_phase_lowpass(v, order, cutoff, edges), rmv, None, "Q")


def stable_inverse(n: int, inverse) -> LinearMap:
    """A :class:`cosim.filters.StableInverse` as a map: a lead by the model's delay, its causal filter,
    one anti-causal pass per zero outside the unit circle.  Each causal factor C with a zero start is
    lower-triangular Toeplitz, so C' = R C R (R reverses time) and an anti-causal pass R C R has the
    transpose C."""
    lead = shift_ahead(n, inverse.delay)
    fir = len(inverse.causal_den) == 1 and not len(inverse.unstable)
    taps = inverse.causal_num / inverse.causal_den[0] / inverse.gain if fir else None
    if not fir:    # a model with zeros: recursive factors (an FIR inverse never pays scipy.signal's 0.8 s import)
        from scipy import signal

    def causal(x):
        if fir:
            return LowerToeplitz(np.concatenate([taps, np.zeros(max(0, n - len(taps)))])[:n]).matvec(x)
        return signal.lfilter(inverse.causal_num, inverse.causal_den, x, axis=0) / inverse.gain

    def anti(z, y, transposed):
        b, a = [0.0, -1.0 / z], [1.0, -1.0 / z]
        return signal.lfilter(b, a, y, axis=0) if transposed else signal.lfilter(b, a, y[::-1], axis=0)[::-1]

    def mv(v):
        y = causal(lead.matvec(np.asarray(v, dtype=float)))
        if len(inverse.unstable):
            y = y.astype(complex)
            for z in inverse.unstable:
                y = anti(z, y, False)
        return np.real(y)

    def rmv(w):
        y = np.asarray(w, dtype=float)
        if len(inverse.unstable):
            y = y.astype(complex)
            for z in inverse.unstable[::-1]:
                y = anti(z, y, True)
        y = causal(y[::-1])[::-1]
        return lead.rmatvec(np.real(y))

    upper = inverse.delay if not len(inverse.unstable) else None
    return LinearMap(n, mv, rmv, upper, "T^-1")


def cholesky_solver(factor):
    """x = A^-1 b for a scipy.linalg.cho_factor ``factor`` of a symmetric A (LAPACK potrs directly:
    scipy's cho_solve checks its input on every call, which costs more than the solve at N = 2000)."""
    from scipy.linalg import lapack

    c, lower = factor

    def solve(b):
        x, info = lapack.dpotrs(c, np.asarray(b, dtype=float), lower=lower)
        if info:
            raise ValueError(f"potrs failed (info = {info})")
        return x

    return solve


def quadratic_maps(learner, ch: int) -> tuple[LinearMap, LinearMap]:
    """A_u and A_e of the lifted quadratic learners (``quadratic``, ``noilc``) from their own factor
    of F = (w_u + lam) I + w_e T'T: A_u = F^-1 (lam I + w_e T'T) (noilc: I), A_e = F^-1 w_e T', each
    product one Cholesky solve and FFT products with the model's T."""
    T = LowerToeplitz(learner.T[ch][:, 0])
    solve = cholesky_solver(learner.factor[ch])
    n, lam, w_e = T.n, learner.lam[ch], learner.w_e[ch]
    A_e = LinearMap(n, lambda e: solve(w_e * T.rmatvec(e)), lambda w: w_e * T.matvec(solve(w)), None, "F^-1 T'")
    if learner.name == "noilc":
        return identity(n), A_e

    def inner(v):
        return lam * v + w_e * T.rmatvec(T.matvec(v))

    A_u = LinearMap(n, lambda v: solve(inner(v)), lambda w: inner(solve(w)), None, "F^-1 (lam I + T'T)")
    return A_u, A_e


# --- the criteria ------------------------------------------------------------------------------

def roundoff(n: int, scale: float) -> float:
    """Roundoff of a product by an n x n map of norm ``scale``: a few n eps ||H||."""
    return 4.0 * n * EPS * max(scale, EPS)


def sigma_lanczos(H: LinearMap, tol: float = 1e-12, steps: int = 160, seed: int = 0, extra: float = 0.0,
                  threshold: float | None = 1.0) -> Criterion:
    """sigma_max(H) by Golub-Kahan-Lanczos bidiagonalization with full reorthogonalization (the basis:
    2 x 161 vectors of N).

    The top singular triplet (s, u, v) of the bidiagonal B_k gives H v = s u exactly and
    H' u = s v + beta_k x_k v_k+1: a singular value of H lies within |beta_k x_k| of s (s <= sigma_max
    always, the Ritz values interlace).  Stops when that residual is below ``tol`` s, when s is farther
    from ``threshold`` than four times its bound (residual + ``extra`` + roundoff: the status is
    decided), or after ``steps`` steps.  The bound is the residual plus ``extra`` plus roundoff."""
    n = H.n
    rng = np.random.default_rng(seed)
    steps = min(steps, n)
    V = np.zeros((steps + 1, n))
    U = np.zeros((steps, n))
    alpha = np.zeros(steps)
    beta = np.zeros(steps)
    v = rng.standard_normal(n)
    V[0] = v / np.linalg.norm(v)
    s, residual, k = 0.0, np.inf, 0
    for k in range(steps):
        p = H.matvec(V[k])
        if k:
            p -= beta[k - 1] * U[k - 1]
        p -= U[:k].T @ (U[:k] @ p)
        alpha[k] = np.linalg.norm(p)
        if alpha[k] == 0:
            break
        U[k] = p / alpha[k]
        r = H.rmatvec(U[k]) - alpha[k] * V[k]
        r -= V[:k + 1].T @ (V[:k + 1] @ r)
        r -= V[:k + 1].T @ (V[:k + 1] @ r)
        beta[k] = np.linalg.norm(r)
        if beta[k] > 0:
            V[k + 1] = r / beta[k]
        if beta[k] > 0 and k + 1 < steps and k % 4 != 3:     # B's SVD every fourth step (it costs more than a product)
            continue
        s, x_last = top_bidiagonal(alpha[:k + 1], beta[:k])
        residual = abs(beta[k] * x_last)
        bound = residual + extra + roundoff(n, s)
        if residual <= tol * s or beta[k] == 0:
            break
        if threshold is not None and abs(s - threshold) > 4 * bound and residual <= 1e-6 * s:
            break
    return Criterion(s, residual + extra + roundoff(n, s), f"Lanczos bidiagonalization, {k + 1} steps")


def top_bidiagonal(alpha: np.ndarray, beta: np.ndarray) -> tuple[float, float]:
    """The largest singular value s of the upper bidiagonal B (diagonal ``alpha``, superdiagonal ``beta``)
    and the last entry of its left singular vector, from the top eigenpair of the tridiagonal B B'.

    numpy's symmetric eigensolver on B B' (k <= 161; the caller holds BLAS to one thread, whose
    spinning threads on a shared machine made a dense SVD of B 20x slower than the products), not
    scipy.linalg's tridiagonal one: importing scipy.linalg costs more than a short analysis' products."""
    k = len(alpha)
    if k == 1:
        return float(abs(alpha[0])), 1.0
    diagonal = alpha ** 2
    diagonal[:-1] += beta ** 2
    off = beta * alpha[1:]
    BBt = np.diag(diagonal) + np.diag(off, 1) + np.diag(off, -1)
    values, vectors = np.linalg.eigh(BBt)
    return float(np.sqrt(max(values[-1], 0.0))), float(vectors[-1, -1])


def sigma_dense(M: np.ndarray) -> Criterion:
    s = float(np.linalg.norm(M, 2))
    return Criterion(s, roundoff(M.shape[0], s), "dense SVD")


def rho_triangular(H: LinearMap, scale: float) -> Criterion | None:
    """rho of a lower-triangular H whose factors are Toeplitz: its diagonal, read at the first, middle
    and last sample (they agree to rounding when the structure holds; None when they do not)."""
    n = H.n
    picks = sorted({0, n // 2, n - 1})
    E = np.zeros((n, len(picks)))
    E[picks, range(len(picks))] = 1.0
    diagonal = np.asarray(H.matvec(E))[picks, range(len(picks))]
    bound = 16 * EPS * np.log2(max(n, 2)) * max(scale, 1.0)
    if np.ptp(diagonal) > 2 * bound:
        return None
    return Criterion(float(np.max(np.abs(diagonal))), bound, "diagonal of a lower-triangular map")


def rho_dense(M: np.ndarray, sigma: float) -> Criterion:
    """rho by dense eigenvalues; the bound is the dominant eigenvalue's condition number 1/|y'x| times
    the backward error n eps ||H||."""
    import scipy.linalg

    values, left, right = scipy.linalg.eig(M, left=True, right=True, check_finite=False)
    i = int(np.argmax(np.abs(values)))
    cond = eigen_condition(left[:, i], right[:, i])
    return Criterion(float(abs(values[i])), cond * roundoff(M.shape[0], sigma), "dense eigenvalues")


def eigen_condition(y: np.ndarray, x: np.ndarray) -> float:
    denominator = abs(np.vdot(y, x))
    return float(np.linalg.norm(y) * np.linalg.norm(x) / denominator) if denominator > 0 else np.inf


#: ARPACK restarts allowed for rho: a far-from-normal H (a lead past the delay, a zero-phase Q) may
#: not converge at all, and its eigenvalue would then be ill-conditioned anyway
ARNOLDI_RESTARTS = 5


def rho_power_bound(H: LinearMap, sigma: float, extra: float = 0.0, powers=(4, 16, 64),
                    budget: float = 3e6) -> Criterion:
    """An upper bound of rho(H) that needs no eigenvalue: rho(H) <= ||H^k||^(1/k) for every k (Gelfand),
    ||H^k|| = sigma_max(H^k) by Lanczos (k products of H and k of H' per step), for k in ``powers`` until
    the bound is below 1.

    A far-from-normal map (a lead past the delay, a zero-phase Q) has sigma > 1 and eigenvalues that
    Arnoldi iteration cannot pin down; its powers still contract when rho < 1, and this bound proves it
    (Theorem 1 at this N) without settling rho itself.  ``extra`` bounds ||dH|| (the Markov parameters'
    error): (||H|| + ||dH||)^k - ||H||^k bounds ||(H + dH)^k - H^k|| and is added before the k-th root,
    so the bound holds for the true H.  ``budget`` caps the work at that many sample-products (n times
    the products of H and H'; 3e6 is a few tenths of a second), so that the analysis stays cheaper than
    the run whatever N is: a power whose Lanczos would not fit in what is left is not tried.  Returns
    ``upper`` only (``value`` None): met when the smallest bound found is below 1, else not determined."""
    best, how = np.inf, "not tried"
    left = budget / H.n
    for k in powers:
        steps = min(40, int(left // (2 * k)))
        if steps < 8:
            break

        def mv(v, k=k):
            for _ in range(k):
                v = H.matvec(v)
            return v

        def rmv(w, k=k):
            for _ in range(k):
                w = H.rmatvec(w)
            return w

        power = LinearMap(H.n, mv, rmv, None, f"{H.label}^{k}")
        s = sigma_lanczos(power, tol=1e-3, steps=steps, threshold=1.0)
        left -= 2 * k * steps
        perturbed = (sigma + extra) ** k - sigma ** k if extra > 0 else 0.0
        upper = (s.value + s.bound + perturbed + k * roundoff(H.n, s.value)) ** (1.0 / k)
        if upper < best:
            best, how = upper, f"||H^{k}||^(1/{k}) (Gelfand: rho <= ||H^k||^(1/k))"
        if best < 1.0:
            break
    return Criterion(None, np.inf, f"bounded by {how}" if np.isfinite(best) else "power bound not computed",
                     upper=best if np.isfinite(best) else None)


def rho_arnoldi(H: LinearMap, sigma: float | None, scale: float) -> Criterion:
    """rho by Arnoldi iteration (ARPACK) on H's products, the left eigenvector from H' (when known) for the
    eigenvalue's condition; the bound is cond x (the Ritz pair's residual + roundoff)."""
    from scipy.sparse.linalg import ArpackError, ArpackNoConvergence, LinearOperator, eigs

    n = H.n
    op = LinearOperator((n, n), matvec=lambda v: H.matvec(np.real(np.ravel(v))), dtype=float)
    v0 = np.random.default_rng(1).standard_normal(n)
    try:
        values, vectors = eigs(op, k=1, which="LM", maxiter=ARNOLDI_RESTARTS, tol=1e-10, v0=v0, ncv=min(n - 1, 24))
    except (ArpackNoConvergence, ArpackError) as exc:
        return Criterion(None, np.inf, f"Arnoldi iteration failed ({str(exc).split('.')[0]})")
    value, x = values[0], vectors[:, 0]
    Hx = H.matvec(np.real(x)) + 1j * H.matvec(np.imag(x))
    residual = float(np.linalg.norm(Hx - value * x) / np.linalg.norm(x))
    cond, method = np.inf, "Arnoldi iteration (its eigenvalue's condition unknown: no transpose)"
    if H.rmatvec is not None:
        opT = LinearOperator((n, n), matvec=lambda v: H.rmatvec(np.real(np.ravel(v))), dtype=float)
        try:
            valuesT, vectorsT = eigs(opT, k=3 if n > 8 else 1, which="LM", maxiter=ARNOLDI_RESTARTS, tol=1e-10,
                                     v0=v0, ncv=min(n - 1, 24))
            j = int(np.argmin(np.abs(valuesT - value)))
            if abs(valuesT[j] - value) <= 1e-6 * max(abs(value), 1e-300):
                cond = eigen_condition(vectorsT[:, j], x)
                method = "Arnoldi iteration on H and H'"
        except (ArpackNoConvergence, ArpackError):
            pass
    return Criterion(float(abs(value)), cond * (residual + roundoff(n, scale)), method)


def frequency_sup(values: np.ndarray, w: np.ndarray, response, peaks: int = 3, points: int = 33) -> Criterion:
    """sup_w of a nonnegative function given by its ``values`` on the grid ``w``, refined by
    ``response(w')`` around its ``peaks`` largest samples on ``points`` points within one grid step each
    side.  The bound is what the refinement added (the grid's resolution) plus roundoff."""
    values = np.asarray(values, dtype=float)
    coarse = float(np.max(values))
    step = float(np.max(np.diff(w))) if len(w) > 1 else np.pi
    best = coarse
    for i in np.argsort(values)[::-1][:peaks]:
        fine = np.clip(np.linspace(w[i] - step, w[i] + step, points), 1e-12, np.pi)
        best = max(best, float(np.max(response(fine))))
    return Criterion(best, (best - coarse) + 64 * EPS * max(best, 1.0), "FFT grid, refined at its peaks")


def frequency_grid_response(g: np.ndarray, n_freq: int) -> np.ndarray:
    """T(e^{iw}) of the Markov parameters ``g`` at w = pi j / n_freq, j = 1..n_freq, by one real FFT
    (O(N log N), not an n_freq x N product)."""
    length = 2 * n_freq * max(1, -(-len(g) // (2 * n_freq)))
    return np.fft.rfft(np.asarray(g, dtype=float), length)[length // (2 * n_freq)::length // (2 * n_freq)][:n_freq]


def dtft(g: np.ndarray, w: np.ndarray) -> np.ndarray:
    """sum_k g(k) e^{-i w k} at a few frequencies (O(N) each)."""
    return np.exp(-1j * np.outer(np.atleast_1d(w), np.arange(len(g)))) @ np.asarray(g, dtype=float)


# --- the lifted quadratic learners in closed form ------------------------------------------------

@dataclass
class QuadraticBounds:
    """What the structure of ``quadratic`` / ``noilc`` gives without iterating (:func:`quadratic_bounds`).

    With F = c I + w_e T_m'T_m (c = w_u + lam) the learner's own matrix, the iteration map on a plant
    T_p = T_m - D is H = lam F^-1 + A_e D, restricted to the m = N - d inputs that reach the output.
    Its first term is symmetric with the singular values lam / (c + w_e s_i^2), s_i those of the
    model's T_d (T_m without its delay), so sigma of it lies in [``lo``, ``hi``] from the bounds
    1/||h||_1 <= s_min(T_d) <= ||T_d x|| / ||x|| (h the first column of T_d^-1, x a column of it).
    ``delta`` >= ||A_e D|| bounds the second term (zero against the model itself), and ``A_e_norm`` >= ||A_e||."""

    lo: float
    hi: float
    delta: float
    A_e_norm: float
    note: str
    solver_error: object = None      # () -> the relative error of F^-1 products when they are iterative


def quadratic_bounds(learner, ch: int, g: np.ndarray, d: int) -> QuadraticBounds | None:
    """:class:`QuadraticBounds` for channel ``ch`` of a lifted quadratic learner analysed against the
    Markov parameters ``g`` with delay ``d``, or None when the structure does not hold (the model's
    delay is not d, or its first d Markov parameters are not exactly zero)."""
    T = getattr(learner, "T", None)
    if T is None or learner.name not in ("quadratic", "noilc"):
        return None
    from scipy.linalg import solve_triangular
    Tm = np.asarray(T[ch])
    n = Tm.shape[0]
    gm = Tm[:, 0]
    if d >= n or np.any(gm[:d] != 0) or gm[d] == 0:
        return None
    lam, w_e = float(learner.lam[ch]), float(learner.w_e[ch])
    c = float(learner.w_u[ch]) + lam
    m = n - d
    Td = Tm[d:, :m]
    first = np.zeros(m)
    first[0] = 1.0
    with np.errstate(all="ignore"):
        h = solve_triangular(Td, first, lower=True, check_finite=False)
    finite = np.isfinite(h) & (np.abs(h) < 1e150)
    if finite.all():
        h_1 = float(np.sum(np.abs(h))) * (1 + 1e-6)       # the forward substitution's own error, generously
        x = h
    else:    # T_d^-1 grows past the range (zeros outside the unit circle): its leading part, placed last
        j = int(np.argmin(finite))
        h_1 = np.inf
        x = np.concatenate([np.zeros(m - j), h[:j]])
    s_upper = float(np.linalg.norm(Td @ x) / np.linalg.norm(x)) if np.linalg.norm(x) > 0 else np.inf
    s_lower = 1.0 / h_1 if h_1 > 0 else np.inf
    lo = lam / (c + w_e * s_upper ** 2) if np.isfinite(s_upper) else 0.0
    hi = lam / (c + w_e * s_lower ** 2)
    # ||A_e|| = max_i w_e s_i / (c + w_e s_i^2) <= sqrt(w_e / c) / 2, and <= w_e ||T_m|| / c
    A_e_norm = min(0.5 * np.sqrt(w_e / c) if c > 0 else np.inf, w_e * float(np.sum(np.abs(gm))) / c if c > 0 else np.inf)
    D = np.zeros(n)
    D[d:] = gm[d:] - np.asarray(g, dtype=float)[d:]
    delta = A_e_norm * float(np.sum(np.abs(D))) if np.any(D) else 0.0
    note = (f"lam F^-1 part from the model's smallest singular value, {s_lower:.3g} <= s_min(T_d) <= {s_upper:.3g} "
            f"(one triangular solve); the plant's difference from the model adds at most ||A_e|| ||D||_1 = {delta:.3g}")
    return QuadraticBounds(float(lo), float(hi), float(delta), float(A_e_norm), note)


def sigma_block_lanczos(H: LinearMap, lower: float = 0.0, upper: float = np.inf, extra: float = 0.0,
                        block: int = 8, iterations: int = 5, tol: float = 1e-12, threshold: float = 1.0,
                        seed: int = 0) -> Criterion:
    """sigma_max(H) within [``lower``, ``upper``] (bounds known beforehand) by block Golub-Kahan-Lanczos
    bidiagonalization with full reorthogonalization, ``block`` vectors per product (one block solve
    costs about what two single ones do), at most ``iterations`` blocks.

    The top singular value s of the projection U'HV is a lower bound of sigma_max; s plus the Ritz
    triplet's residual ||B_j x_j|| (the last block's coupling) is the usual upper estimate once the
    triplet has converged (residual <= 1e-6 s; before, ``upper`` stays).  The criterion reports the
    interval [max(lower, s), that upper end] as its midpoint and half width (plus ``extra`` and
    roundoff), and stops as soon as s is above ``threshold`` beyond the margin (not met: s is a lower
    bound), a converged interval is below it or narrower than ``tol`` s, or the iterations are spent."""
    with single_blas_thread():       # k x k projections and n x 8 blocks: small products
        return _sigma_block_lanczos(H, lower, upper, extra, block, iterations, tol, threshold, seed)


def _sigma_block_lanczos(H, lower, upper, extra, block, iterations, tol, threshold, seed) -> Criterion:
    n = H.n
    rng = np.random.default_rng(seed)
    block = max(1, min(block, n // 2 or 1))
    V = [np.linalg.qr(rng.standard_normal((n, block)))[0]]
    U: list[np.ndarray] = []
    HV: list[np.ndarray] = []
    lo, hi, j = lower, upper, 0

    def orthogonalize(X, basis):
        if basis:
            Bm = np.hstack(basis)
            for _ in range(2):
                X = X - Bm @ (Bm.T @ X)
        return X

    for j in range(min(iterations, max(1, n // block - 1))):
        W = np.asarray(H.matvec(V[j]), dtype=float)
        HV.append(W)
        Uj, _ = np.linalg.qr(orthogonalize(W, U))
        U.append(Uj)
        Z = orthogonalize(np.asarray(H.rmatvec(Uj), dtype=float), V)
        Vn, Bj = np.linalg.qr(Z)
        V.append(Vn)
        M = np.hstack(U).T @ np.hstack(HV)
        X, S, _ = np.linalg.svd(M)
        s = float(S[0])
        residual = float(np.linalg.norm(Bj @ X[-block:, 0]))
        # s is a lower bound always; s + residual bounds sigma_max only once the triplet has converged
        # (before that the residual may belong to a lower singular value: a Krylov space this small can
        # miss the top one), so until then the upper end stays the one known beforehand
        converged = residual <= 1e-6 * s
        lo, hi = max(lower, s), (min(upper, s + residual) if converged else upper)
        margin = extra + roundoff(n, s)
        if lo - margin > threshold or (converged and (hi + margin < threshold or hi - lo <= tol * s)):
            break
    hi = max(hi, lo)
    return Criterion(0.5 * (lo + hi), 0.5 * (hi - lo) + extra + roundoff(n, hi),
                     f"structure of the lifted quadratic learner and block Lanczos bidiagonalization, "
                     f"{j + 1} block(s) of {block}")


# --- BLAS threads --------------------------------------------------------------------------------

def _openblas_controls() -> list:
    """(get, set) of each OpenBLAS that numpy and scipy loaded (their wheels' own copies), by ctypes;
    empty where there is none (another BLAS, another platform)."""
    import ctypes
    import glob
    import importlib.util
    import os

    controls = []
    for package in ("numpy", "scipy"):
        spec = importlib.util.find_spec(package)
        if spec is None or not spec.origin:
            continue
        folder = os.path.join(os.path.dirname(os.path.dirname(spec.origin)), f"{package}.libs")
        for path in sorted(glob.glob(os.path.join(folder, "*openblas*.so*"))):
            try:
                lib = ctypes.CDLL(path, mode=getattr(os, "RTLD_NOLOAD", 0) | ctypes.RTLD_GLOBAL)
            except OSError:
                continue      # not loaded by this process: nothing to limit
            for get, set_ in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                              ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                              ("openblas_get_num_threads", "openblas_set_num_threads")):
                if hasattr(lib, get) and hasattr(lib, set_):
                    controls.append((getattr(lib, get), getattr(lib, set_)))
                    break
    return controls


class single_blas_thread:
    """Within it, OpenBLAS runs on one thread: the analysis's products are small (N x 8 blocks, k x k
    projections), and on a shared machine OpenBLAS's spinning threads made them 10-20x slower
    (a 160 x 160 SVD: 0.7 s threaded, 0.03 s on one thread, two cores under load)."""

    def __enter__(self):
        self.saved = []
        for get, set_ in _openblas_controls():
            self.saved.append((set_, int(get())))
            set_(1)
        return self

    def __exit__(self, *exc):
        for set_, count in self.saved:
            set_(count)
        return False


# --- norm-optimal ILC without its dense factor (fnoilc) -------------------------------------------

class NoilcStructure:
    """The lifted NOILC (noilc, q = w_e, r = lam) that an fnoilc learner implements causally, held as
    its model's Toeplitz T and F^-1 by conjugate gradients on FFT products: no N x N product and no
    Cholesky factor (O(N^3) per channel, more than an fnoilc run costs).

    ``T`` (dense, for :func:`quadratic_bounds`'s triangular solve), ``lam``, ``w_e``, ``w_u`` and
    ``name`` as :class:`cosim.learners.quadratic.NormOptimal` has them."""

    name = "noilc"

    def __init__(self, model, n: int, q, r):
        c = len(model.channels)
        self.w_e = np.broadcast_to(np.asarray(q, dtype=float), (c,)).copy()
        self.lam = np.broadcast_to(np.asarray(r, dtype=float), (c,)).copy()
        self.w_u = np.zeros(c)
        self.T = [model[ch].toeplitz(n) for ch in range(c)]
        self.n = n
        #: the largest relative residual any solve stopped at, per channel (enters the bounds)
        self.residual = np.zeros(c)

    def solver(self, ch: int, tol: float = 1e-12, iterations: int = 2000):
        """x = F^-1 b, F = lam I + w_e T'T, by block conjugate gradients (each column its own CG,
        all columns' products at once); F's condition number is at most 1 + w_e ||g||_1^2 / lam."""
        T = LowerToeplitz(self.T[ch][:, 0])
        lam, w_e = float(self.lam[ch]), float(self.w_e[ch])

        def F(x):
            return lam * x + w_e * T.rmatvec(T.matvec(x))

        def solve(b):
            b = np.asarray(b, dtype=float)
            B = b[:, None] if b.ndim == 1 else b
            x = B / (lam + w_e * T.norm1 ** 2)
            r = B - F(x)
            p = r.copy()
            rr = np.sum(r * r, axis=0)
            scale = np.sqrt(np.sum(B * B, axis=0))
            scale[scale == 0] = 1.0
            best, since = np.inf, 0
            for _ in range(iterations):
                worst = float(np.max(np.sqrt(rr) / scale))
                if worst <= tol:
                    break
                best, since = (worst, 0) if worst < 0.9 * best else (best, since + 1)
                if since > 50:       # stagnant at rounding: the residual found below enters the bound
                    break
                Fp = F(p)
                pFp = np.sum(p * Fp, axis=0)
                a = np.where(pFp > 0, rr / np.where(pFp > 0, pFp, 1.0), 0.0)
                x += a * p
                r -= a * Fp
                rr_new = np.sum(r * r, axis=0)
                p = r + np.where(rr > 0, rr_new / np.where(rr > 0, rr, 1.0), 0.0) * p
                rr = rr_new
            true = np.sqrt(np.sum((B - F(x)) ** 2, axis=0)) / scale
            self.residual[ch] = max(self.residual[ch], float(np.max(true)))
            return x[:, 0] if b.ndim == 1 else x

        return solve

    def condition(self, ch: int) -> float:
        return 1.0 + float(self.w_e[ch]) * float(np.sum(np.abs(self.T[ch][:, 0]))) ** 2 / float(self.lam[ch])

    def maps(self, ch: int) -> tuple[LinearMap, LinearMap]:
        """A_u = I and A_e = F^-1 w_e T' (solves by :meth:`solver`)."""
        T = LowerToeplitz(self.T[ch][:, 0])
        solve = self.solver(ch)
        w_e = float(self.w_e[ch])
        A_e = LinearMap(self.n, lambda e: solve(w_e * T.rmatvec(e)), lambda w: w_e * T.matvec(solve(w)), None,
                        "F^-1 T' (CG)")
        return identity(self.n), A_e


def model_response(model, w) -> np.ndarray:
    """T(e^{iw}) of a nominal model (cosim.models.SisoModel): its own ``frequency_response``, except
    that a state-space model's solves (zI - A) x = B go to LAPACK as one stacked call, not one per
    frequency (the same solves, the same numbers; 4096 Python-level ones cost seconds)."""
    A = getattr(model, "A", None)
    order = getattr(model, "order", 0)
    if getattr(model, "fir", None) is not None or A is None or not order:
        return model.frequency_response(w)
    z = np.exp(1j * np.atleast_1d(np.asarray(w, dtype=float)))
    stacked = z[:, None, None] * np.eye(order) - A
    x = np.linalg.solve(stacked, np.broadcast_to(np.asarray(model.B, dtype=complex)[:, None], (len(z), order, 1)))
    return model.D + (x[:, :, 0] @ model.C)
