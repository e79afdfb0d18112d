"""Constrained ILC: a quadratic programme per trial on the nominal model, solved by OSQP."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from ..errors import CosimError, RecipeError
from .protocol import Problem, initial_input, per_channel
from .registry import register

#: OSQP's settings.  ADMM runs to 1e-7; the active set of its iterate is then refined by
#: primal-dual active-set steps on the sparse KKT system until the KKT conditions hold, which gives the
#: QP's solution to rounding (OSQP's own polishing, tried first, returned solutions 1e-6 off on these
#: long horizons); where that fails ADMM goes on to 1e-10 (TIGHT).  The adaptive rho is updated every
#: 25 iterations rather than on a wall-clock schedule, so the same data give the same iterates (a
#: resumed run replays the learner and must reproduce its inputs bit for bit).
OSQP_SETTINGS = dict(eps_abs=1e-7, eps_rel=1e-7, eps_prim_inf=1e-9, eps_dual_inf=1e-9, max_iter=100_000,
                     polishing=False, warm_starting=True, adaptive_rho=True, adaptive_rho_interval=25,
                     check_termination=25, verbose=False)


#: Active-set steps tried from ADMM's iterate before ADMM goes on to the tight tolerance instead.
ACTIVE_SET_STEPS = 20

#: ADMM's tolerance where the active set of its 1e-7 iterate is not confirmed.
TIGHT = 1e-10

#: How far (relative, at least absolute for bounds below 1) the QP's inequality bounds are drawn in.
MARGIN = 1e-8


def _osqp():
    import osqp

    return osqp


class _ChannelQP:
    """One channel's QP in sparse, non-condensed form (the model's state equations as equalities).

    Variables z = (u, x_1..x_{N-1}, eps): u = u_{k+1}, x_t the state of the nominal model driven by
    u - u_k from rest (x_0 = 0), eps the predicted error e_{k+1} = e_k - T (u - u_k)::

        x_{t+1} = A x_t + B (u_t - u_k(t)),   eps_t = e_k(t) - C x_t - D (u_t - u_k(t))

    minimise q ||eps||^2 + r ||u||^2 + s ||u - u_k||^2 subject to lo <= u <= hi, |u_{t+1} - u_t| <=
    du_max and ref - y_max <= eps <= ref - y_min.  P is diagonal and the constraint matrix banded,
    O(N nx^2) non-zeros, so that OSQP's sparse LDL' factor stays O(N): the data that change from
    trial to trial (u_k, e_k) enter only the linear term and the equality bounds, and the factor is
    kept (``update(q, l, u)``), warm-started from the previous trial's solution.
    """

    def __init__(self, model, n: int, q: float, r: float, s: float, lo: np.ndarray, hi: np.ndarray,
                 du_max: float | None, y_lo: np.ndarray, y_hi: np.ndarray):
        import scipy.sparse as sp   # here, not at import: 0.2 s that runs of other learners do not need

        A, B, C, D = (np.atleast_2d(model.A), np.ravel(model.B), np.ravel(model.C), float(model.D))
        nx = A.shape[0] if model.order else 0
        if nx:   # each state scaled to the largest value its impulse response reaches within the trial
            x, peak = B.copy(), np.abs(B)
            for _ in range(n - 1):
                x = A @ x
                peak = np.maximum(peak, np.abs(x))
            scale = np.where(peak > 0, peak, 1.0)
            A, B, C = A * scale[None, :] / scale[:, None], B / scale, C * scale
        # and eps to the model's largest output per unit input, w: the variable is eps / w
        w = max(float(np.max(np.abs(C))) if nx else 0.0, abs(D)) or 1.0
        C, D = C / w, D / w
        self.w = w
        self.q, self.r, self.s = q, r, s
        self.n, self.nx, self.B, self.D = n, nx, B, D
        nxs = (n - 1) * nx
        self.nz = n + nxs + n
        rows, lower, upper = [], [], []
        # dynamics: x_{t+1} - A x_t - B u_t = -B u_k(t),  t = 0..n-2 (x_0 = 0)
        if nx:
            X = sp.identity(nxs, format="csc") - sp.kron(sp.eye(n - 1, k=-1), sp.csc_matrix(A))
            U = sp.kron(sp.eye(n - 1, n), sp.csc_matrix(-B[:, None]))
            rows.append(sp.hstack([U, X, sp.csc_matrix((nxs, n))]))
        # output: eps_t + C x_t + D u_t = e_k(t) + D u_k(t),  t = 0..n-1
        Xo = sp.kron(sp.eye(n, n - 1, k=-1), sp.csc_matrix(C[None, :])) if nx else sp.csc_matrix((n, 0))
        rows.append(sp.hstack([D * sp.identity(n), Xo, sp.identity(n)]))
        self.n_eq = nxs + n
        zeros_x = sp.csc_matrix((n, nxs))
        if np.isfinite(lo).any() or np.isfinite(hi).any():
            rows.append(sp.hstack([sp.identity(n), zeros_x, sp.csc_matrix((n, n))]))
            lower.append(lo)
            upper.append(hi)
        if du_max is not None and np.isfinite(du_max):
            Dm = sp.eye(n - 1, n, k=1) - sp.eye(n - 1, n)
            rows.append(sp.hstack([Dm, sp.csc_matrix((n - 1, nxs)), sp.csc_matrix((n - 1, n))]))
            lower.append(np.full(n - 1, -du_max))
            upper.append(np.full(n - 1, du_max))
        if np.isfinite(y_lo).any() or np.isfinite(y_hi).any():
            rows.append(sp.hstack([sp.csc_matrix((n, n)), zeros_x, sp.identity(n)]))
            lower.append(y_lo / w)
            upper.append(y_hi / w)
        self.Acon = sp.vstack(rows, format="csc")
        self.lower_ineq = np.concatenate(lower) if lower else np.zeros(0)
        self.upper_ineq = np.concatenate(upper) if upper else np.zeros(0)
        # ADMM meets an inequality to its tolerance (~1e-9 here), from either side: the QP's bounds are
        # drawn in by MARGIN, relatively, so that its solution meets the recipe's bounds themselves
        # (a solution moves by ~MARGIN, far inside the 1e-6 of the tests against a dense solver)
        self.bounds = (lo, hi)
        finite = lambda x: np.where(np.isfinite(x), np.abs(x), 0.0)   # noqa: E731
        inset = MARGIN * np.maximum(1.0, np.maximum(finite(self.lower_ineq), finite(self.upper_ineq)))
        inset = np.minimum(inset, 0.25 * np.maximum(self.upper_ineq - self.lower_ineq, 0.0))
        self.lower_ineq, self.upper_ineq = self.lower_ineq + inset, self.upper_ineq - inset
        self.P = sp.diags(np.concatenate([np.full(n, 2.0 * (r + s)), np.zeros(nxs), np.full(n, 2.0 * q * w * w)]),
                          format="csc")
        self.solver = None
        self.warm = None     # OSQP's last primal and dual iterates and step size rho: what its next solve starts from
        if not (np.isfinite(self.P.data).all() and np.isfinite(self.Acon.data).all()):
            raise RecipeError("[learner] constrained: the weights q, r, s or the nominal model give a QP that is not "
                              "finite (an overflow): expected weights and a [model] of sensible size")

    def nnz(self) -> int:
        return int(self.Acon.nnz + self.P.nnz)

    def _data(self, u_k: np.ndarray, e_k: np.ndarray):
        c = np.zeros(self.nz)
        c[:self.n] = -2.0 * self.s * u_k
        eq = np.concatenate([-np.kron(u_k[:-1], self.B) if self.nx else np.zeros(0), e_k / self.w + self.D * u_k])
        lower = np.concatenate([eq, self.lower_ineq])
        upper = np.concatenate([eq, self.upper_ineq])
        # OSQP takes +-inf as "no bound" (it clips them to its OSQP_INFTY)
        return c, lower, upper

    def solve(self, u_k: np.ndarray, e_k: np.ndarray):
        """u_{k+1} and OSQP's result; raises CosimError (with the status) unless solved."""
        osqp = _osqp()
        c, lower, upper = self._data(u_k, e_k)
        if not (np.isfinite(c).all() and np.isfinite(lower[:self.n_eq]).all()):
            raise CosimError("[learner] constrained: the trial's input or error is not finite: no QP to solve")
        try:
            if self.solver is None:
                self.solver = osqp.OSQP()
                self.solver.setup(self.P, c, self.Acon, lower, upper, **OSQP_SETTINGS)
                if self.warm is not None:   # restored from a stored state: start where the last solve ended
                    x, y, rho = self.warm
                    self.solver.update_settings(rho=rho)
                    self.solver.warm_start(x=x, y=y)
            else:   # only the linear term and the bounds change: OSQP keeps its factorization
                self.solver.update(q=c, l=lower, u=upper)
            result = self.solver.solve(raise_error=False)
            x = self._active_set_solution(result, c, lower, upper)
            if x is None:   # the active set is not confirmed: ADMM on, to the tight tolerance
                self.solver.update_settings(eps_abs=TIGHT, eps_rel=TIGHT)
                result = self.solver.solve(raise_error=False)
                self.solver.update_settings(eps_abs=OSQP_SETTINGS["eps_abs"], eps_rel=OSQP_SETTINGS["eps_rel"])
                x = result.x
            self.warm = (np.array(result.x, float), np.array(result.y, float), float(result.info.rho_estimate))
        except Exception as exc:   # noqa: BLE001 - OSQP's own errors are numbered, not worded
            raise CosimError(f"[learner] constrained: OSQP failed on the QP ({type(exc).__name__} {exc}): check "
                             "the weights q, r, s and the [model]") from None
        return np.clip(x[:self.n], *self.bounds), result

    def _active_set_solution(self, result, c, lower, upper):
        """The QP's exact solution on the active set of OSQP's (moderately accurate) ADMM iterate, or
        None unless it is confirmed: every other inequality met, and every active one's multiplier of
        the right sign (the KKT conditions, so for a convex QP the optimum).  One sparse LU of the
        KKT matrix [P A_act'; A_act 0]."""
        import scipy.sparse as sp   # here, not at import: 0.2 s that runs of other learners do not need

        from scipy.sparse.linalg import splu

        if result.info.status_val != _osqp().SolverStatus.OSQP_SOLVED:
            return None
        x, y = np.asarray(result.x, float), np.asarray(result.y, float)
        A = self.Acon
        ax = A @ x
        ineq = np.arange(A.shape[0]) >= self.n_eq
        # near a bound: within 1e-6 (relative), and within 1e-3 of the row's range (a rate limit of 1e-5)
        width = np.where(np.isfinite(upper - lower), upper - lower, np.inf)
        dual = 1e-9 * max(1.0, float(np.max(np.abs(y[ineq]), initial=0.0)))
        near = np.minimum(1e-6 * (1.0 + np.abs(np.where(np.isfinite(lower), lower, 0.0))), 1e-3 * width)
        at_lo = ineq & (ax - lower <= near) & (y < -dual)
        near = np.minimum(1e-6 * (1.0 + np.abs(np.where(np.isfinite(upper), upper, 0.0))), 1e-3 * width)
        at_hi = ineq & (upper - ax <= near) & (y > dual)
        slack_lo = 0.25 * MARGIN * (1.0 + np.abs(np.where(np.isfinite(lower), lower, 0.0)))
        slack_hi = 0.25 * MARGIN * (1.0 + np.abs(np.where(np.isfinite(upper), upper, 0.0)))
        seen = set()
        for _ in range(ACTIVE_SET_STEPS):   # primal-dual active-set steps from ADMM's guess
            key = (at_lo.tobytes(), at_hi.tobytes())
            if key in seen:
                return None
            seen.add(key)
            rows = np.nonzero(~ineq | at_lo | at_hi)[0]
            A_act = A[rows]
            b = np.where(at_lo[rows], lower[rows], upper[rows])
            kkt = sp.bmat([[self.P, A_act.T], [A_act, None]], format="csc")
            try:
                solution = splu(kkt).solve(np.concatenate([-c, b]))
            except RuntimeError:   # a singular KKT matrix (dependent active rows)
                return None
            if not np.isfinite(solution).all():
                return None
            z = solution[:self.nz]
            lam = np.zeros(A.shape[0])
            lam[rows] = solution[self.nz:]
            az = A @ z
            below, above = ineq & (az < lower - slack_lo), ineq & (az > upper + slack_hi)
            scale = 1e-9 * max(1.0, float(np.max(np.abs(lam), initial=0.0)))
            wrong_lo, wrong_hi = at_lo & (lam > scale), at_hi & (lam < -scale)
            if not (below.any() or above.any() or wrong_lo.any() or wrong_hi.any()):
                return z          # the KKT conditions hold: the optimum of the convex QP
            at_lo = (at_lo & ~wrong_lo) | below
            at_hi = (at_hi & ~wrong_hi) | above
        return None

    def status(self, result) -> str:
        return str(getattr(result.info, "status", result.info.status_val))


def _bounds(value, c: int, key: str) -> list[float]:
    out = per_channel(value, c, f"[learner] {key}")
    return [(-np.inf if key.endswith("min") else np.inf) if v is None else float(v) for v in out]


@register
class Constrained:
    """Constrained ILC: per trial, on the nominal model T of ``[model]``, per channel::

        u_{k+1} = argmin_u  q ||e_{k+1}||^2 + r ||u||^2 + s ||u - u_k||^2,
                  e_{k+1} = e_k - T (u - u_k)                     (the predicted error)
        subject to  u_min <= p(t) <= u_max,   p = r + u (ilc_enters = "reference") or u ("input"),
                    |u(t+1) - u(t)| <= du_max,
                    y_min <= r(t) - e_{k+1}(t) <= y_max           (the predicted learned output)

    a convex QP solved by OSQP (sparse, non-condensed: the model's state equations are equality
    constraints, so the factor is O(N); the factorization is kept across trials, since only the
    linear term and the equality bounds change, and each solve is warm-started from the previous
    one), its ADMM iterate's active set then refined until the KKT conditions hold (the exact
    solution).  Measured by scripts/constrained_model_free_numbers.py: 0.24-0.6 s per trial on the
    gantry, N = 2000 x 3 channels (2 cores, idle to loaded); with many active rate limits ADMM needs
    more iterations (recipes/lpmsm_constrained.toml, N = 2048: ~0.5 s per trial).  u_min/u_max
    bound the plant input, du_max the ILC signal's change between consecutive samples (a rate limit
    times the step).

    Weights as in ``quadratic``: q = w_e, r = rho, s = lam.  With no bound active it is Algorithm 3
    exactly (``quadratic``; and ``noilc`` for r = 0, s = noilc's r, q = noilc's q).  s = 0 is allowed
    (then r > 0: with r = s = 0 the inputs past the model's delay would be undetermined).

    Index convention: the whole trial at once, samples 0..N-1, as ``quadratic``.  The bounds hold in
    every trial: u_0 must meet the input bounds (checked before trial 0), and every later input is the
    QP's solution; y_min/y_max hold on the model's prediction, which the plant meets to model error.

    Convergence: with an exact model and a feasible set C, the iteration is the proximal-point method
    on J(u) = q ||e(u)||^2 + r ||u||^2 over C (step weight s): J decreases monotonically to its minimum
    over C.  With no bound active at the limit that is the unconstrained limit of ``quadratic`` (its
    rate lam/(rho + lam + w_e s_i^2) per singular value s_i of T); active bounds can only slow the
    convergence or stop it at a higher cost, never improve on it.
    """

    name: typing.ClassVar[str] = "constrained"

    @dataclass(frozen=True)
    class Params:
        q: float | tuple[float, ...] = field(default=1.0, metadata={
            "doc": "Q, weight on the predicted error e_{k+1} (quadratic's w_e)", "gt": 0.0})
        r: float | tuple[float, ...] = field(default=0.0, metadata={
            "doc": "R, weight on u_{k+1} (quadratic's rho)", "ge": 0.0})
        s: float | tuple[float, ...] = field(default=0.01, metadata={
            "doc": "S, weight on u_{k+1} - u_k (quadratic's lam; 0 allowed when r > 0)", "ge": 0.0})
        u_min: float | tuple[float, ...] | None = field(default=None, metadata={
            "unit": "input unit", "doc": "lower bound of the plant input (r + u or u); absent: none",
            "allow_inf": True})
        u_max: float | tuple[float, ...] | None = field(default=None, metadata={
            "unit": "input unit", "doc": "upper bound of the plant input (r + u or u); absent: none",
            "allow_inf": True})
        du_max: float | tuple[float, ...] | None = field(default=None, metadata={
            "unit": "input unit", "doc": "largest change of the ILC signal u between consecutive samples; "
            "absent: none", "ge": 0.0, "allow_inf": True})
        y_min: float | tuple[float, ...] | None = field(default=None, metadata={
            "unit": "output unit", "doc": "lower bound of the predicted output r - e_{k+1}; absent: none",
            "allow_inf": True})
        y_max: float | tuple[float, ...] | None = field(default=None, metadata={
            "unit": "output unit", "doc": "upper bound of the predicted output r - e_{k+1}; absent: none",
            "allow_inf": True})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})

    def __init__(self, problem: Problem, params: Params):
        from ..budget import check_memory

        self.problem, self.params = problem, params
        if problem.model is None:
            needs = "y_min/y_max bound the predicted output, which" if (params.y_min is not None or
                                                                       params.y_max is not None) else "the QP"
            raise RecipeError(f"[learner] {self.name}: {needs} needs a nominal model to predict e_(k+1): add a "
                              "[model] table (kind = \"tf\", \"zpk\", \"arx\" or \"impulse\")")
        model = problem.model
        n, c = problem.n_samples, problem.n_channels
        if len(model.channels) != c:
            raise RecipeError(f"[learner] {self.name}: the model has {len(model.channels)} channels but the trial {c}")
        self.q, self.r, self.s = (per_channel(x, c, f"[learner] {k}") for k, x in
                                  (("q", params.q), ("r", params.r), ("s", params.s)))
        self.u_min, self.u_max = _bounds(params.u_min, c, "u_min"), _bounds(params.u_max, c, "u_max")
        self.du_max = _bounds(params.du_max, c, "du_max")
        self.y_min, self.y_max = _bounds(params.y_min, c, "y_min"), _bounds(params.y_max, c, "y_max")
        for ch in range(c):
            if self.r[ch] + self.s[ch] == 0:
                raise RecipeError(f"[learner] {self.name}: r and s are both 0 (channel {ch}): expected r > 0 or "
                                  "s > 0, else the inputs the model's delay keeps from the output are undetermined")
            for lo, hi, low, high in (("u_min", "u_max", self.u_min, self.u_max),
                                      ("y_min", "y_max", self.y_min, self.y_max)):
                if not low[ch] <= high[ch]:
                    raise RecipeError(f"[learner] {self.name}: infeasible bounds: {lo} = {low[ch]:g} > {hi} = "
                                      f"{high[ch]:g} (channel {ch}): expected {lo} <= {hi}")
        nx = max((m.order for m in model.channels), default=0)
        check_memory(8.0 * 40 * c * n * (nx * nx + 3 * nx + 6), f"the constrained learner's QPs on N = {n} samples "
                     f"x {c} channel(s), model order {nx} (OSQP's sparse factor)", "[learner]")
        r = problem.reference
        self.offset = r if problem.ilc_enters == "reference" else np.zeros_like(r)
        self.qps = []
        for ch in range(c):
            lo, hi = self.u_min[ch] - self.offset[:, ch], self.u_max[ch] - self.offset[:, ch]
            du = None if np.isinf(self.du_max[ch]) else self.du_max[ch]
            y_lo, y_hi = r[:, ch] - self.y_max[ch], r[:, ch] - self.y_min[ch]
            self.qps.append(_ChannelQP(model[ch], n, self.q[ch], self.r[ch], self.s[ch], lo, hi, du, y_lo, y_hi))
        self._check_feasible()
        self.solve_times: list[float] = []

    # --- before trial 0 ----------------------------------------------------------------------------

    def _check_feasible(self) -> None:
        """Refuse, naming the bound, a bound set that u_0 or (for y bounds) every input violates."""
        u0 = self.initial_input()
        p = self.offset + u0
        for ch in range(self.problem.n_channels):
            where = f"[learner] {self.name}: infeasible bounds (channel {ch})"
            for key, bad in (("u_min", p[:, ch] < self.u_min[ch]), ("u_max", p[:, ch] > self.u_max[ch])):
                if bad.any():
                    t = int(np.argmax(bad))
                    raise RecipeError(f"{where}: trial 0's plant input (u0 = \"{self.params.u0}\") is {p[t, ch]:g} "
                                      f"at sample {t}, past {key} = {getattr(self, key)[ch]:g}: expected u_0 within "
                                      "the input bounds")
            step = np.abs(np.diff(u0[:, ch]))
            if (step > self.du_max[ch]).any():
                t = int(np.argmax(step > self.du_max[ch]))
                raise RecipeError(f"{where}: trial 0's input u_0 (u0 = \"{self.params.u0}\") changes by {step[t]:g} "
                                  f"at sample {t}, past du_max = {self.du_max[ch]:g}")
            if np.isinf(self.y_min[ch]) and np.isinf(self.y_max[ch]):
                continue
            # is there any input within the input bounds whose nominal output meets y_min/y_max?  On the
            # model from rest: e = r - T p_0 for u_0, then the QP of trial 1 with each bound alone, then both
            qp = self.qps[ch]
            model = self.problem.model[ch]
            e_nominal = self.problem.reference[:, ch] - model.apply(p[:, ch])
            keys = [k for k in ("y_max", "y_min") if np.isfinite(getattr(self, k)[ch])]
            trials = [[k] for k in keys] + ([keys] if len(keys) == 2 else [])
            for subset in trials:
                lo, hi = self._y_rows(ch, subset)
                test = _ChannelQP(model, self.problem.n_samples, qp.q, qp.r, qp.s,
                                  self.u_min[ch] - self.offset[:, ch], self.u_max[ch] - self.offset[:, ch],
                                  None if np.isinf(self.du_max[ch]) else self.du_max[ch], lo, hi)
                try:
                    _, result = test.solve(u0[:, ch], e_nominal)
                except CosimError as exc:
                    raise RecipeError(f"{where}: checking y_min/y_max on the nominal model: {exc}") from None
                status = result.info.status_val
                if status in (_osqp().SolverStatus.OSQP_PRIMAL_INFEASIBLE,
                              _osqp().SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
                    named = " and ".join(f"{k} = {getattr(self, k)[ch]:g}" for k in subset)
                    raise RecipeError(f"{where}: no input within the input bounds keeps the nominal model's output "
                                      f"within {named} (e.g. at the samples before the model's first response): "
                                      "expected output bounds the plant can meet")

    def _y_rows(self, ch: int, keys: list[str]) -> tuple[np.ndarray, np.ndarray]:
        r = self.problem.reference[:, ch]
        y_max = self.y_max[ch] if "y_max" in keys else np.inf
        y_min = self.y_min[ch] if "y_min" in keys else -np.inf
        return r - y_max, r - y_min

    # --- the protocol ------------------------------------------------------------------------------

    def initial_input(self) -> np.ndarray:
        return initial_input(self.problem, self.params.u0)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        import time

        osqp = _osqp()
        nxt = np.empty_like(u)
        started = time.perf_counter()
        for ch, qp in enumerate(self.qps):
            nxt[:, ch], result = qp.solve(np.asarray(u[:, ch], float), np.asarray(e[:, ch], float))
            status = result.info.status_val
            infeasible = (osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE, osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE)
            if status in infeasible:
                raise CosimError(f"[learner] {self.name}: after trial {k}, channel {ch}: the QP is infeasible: no "
                                 "input within the bounds keeps the output predicted from this trial within y_min/y_max "
                                 "(the plant left them by more than the model can correct)")
            if status != osqp.SolverStatus.OSQP_SOLVED:
                raise CosimError(f"[learner] {self.name}: after trial {k}, channel {ch}: OSQP did not solve the QP "
                                 f"({result.info.status}, {result.info.iter} iterations)")
        self.solve_times.append(time.perf_counter() - started)
        return nxt

    def state(self) -> dict:
        """Per channel, OSQP's last iterates and rho (its next solve is warm-started from them), and the
        solve times so far."""
        out = {"solve_times": np.array(self.solve_times, dtype=float)}
        for ch, qp in enumerate(self.qps):
            if qp.warm is not None:
                out[f"warm_x[{ch}]"], out[f"warm_y[{ch}]"], out[f"warm_rho[{ch}]"] = qp.warm
        return out

    def restore(self, state: dict) -> None:
        self.solve_times = [float(t) for t in state.get("solve_times", [])]
        for ch, qp in enumerate(self.qps):
            qp.solver = None
            qp.warm = (np.array(state[f"warm_x[{ch}]"], float), np.array(state[f"warm_y[{ch}]"], float),
                       float(state[f"warm_rho[{ch}]"])) if f"warm_x[{ch}]" in state else None

    def analysis_equivalent(self, T_markov=None, T_freq=None):
        """The unconstrained learner ``cosim analyze`` studies in its place: ``quadratic`` with the same
        weights, the limit that bounds can only slow."""
        from .quadratic import Quadratic

        p = self.params
        equivalent = getattr(self, "_equivalent", None)
        if equivalent is None:    # built once: it depends on the weights and the model only, not on T_markov
            equivalent = self._equivalent = Quadratic(self.problem, Quadratic.Params(rho=p.r, lam=p.s, w_e=p.q, u0=p.u0))
        return equivalent, ("analysed without its bounds, as quadratic (w_e = q, rho = r, lam = s): the unconstrained "
                            "limit; active bounds can only slow the convergence or stop it at a higher cost")
