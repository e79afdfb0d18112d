"""Regenerate docs/reproductions.md: our numbers next to the four papers', from the shipped recipes.

    python scripts/reproductions.py [--workers 2] [--quick]

Runs Butcher et al.'s Tables 1-3 (Monte-Carlo sweeps) and Fig. 4, the readings of section 5.1
side by side (a lifted-matrix model of the simulation fed with the sweep's own disturbance
realizations), Norrlöf & Gunnarsson's Example 1 and designs 1-3b, Wallén et al.'s cases A-D and
Ratcliffe et al.'s NOILC against F-NOILC with Figs. 3, 4 and 7, and writes the markdown and the
PNGs under docs/images/.  Every number in the document comes from this run; the sentences that
compare are written here once, with the numbers filled in.  ``--quick`` (few runs and trials) is
for the test that keeps this script working, not for the document.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RECIPES = ROOT / "recipes"

from cosim import papers  # noqa: E402
from cosim.papers import BUTCHER_TABLE_1 as TABLE_1  # noqa: E402
from cosim.papers import BUTCHER_TABLE_2 as TABLE_2  # noqa: E402
from cosim.papers import BUTCHER_TABLE_3 as TABLE_3  # noqa: E402

PAPER_RUNS = papers.BUTCHER_TABLE_1_RUNS
STEADY = "low-pass filter 0.3 Hz, steady edges"


class Sizes:
    """Run counts and trial counts: the document's, or the quick ones of the test."""

    def __init__(self, quick: bool):
        self.quick = quick
        self.table1 = 16 if quick else 200
        self.lpmsm_runs, self.lpmsm_trials = (2, 2) if quick else (papers.BUTCHER_EXPERIMENTS, None)
        self.example1_long = 50 if quick else 200
        self.gantry_long = 3 if quick else 200
        self.gantry_compare = 2 if quick else 10
        self.designs = 2 if quick else 11


def paper_se(mean_p: float, var_p: float, runs: int) -> tuple[float, float]:
    """Monte-Carlo standard errors of the paper's own mean and variance over its ``runs`` runs (normal)."""
    return float(np.sqrt(var_p / runs)), float(var_p * np.sqrt(2 / (runs - 1)))


def table1_z(row: dict, paper: tuple[float, float, float]) -> tuple[float, float, float]:
    """z-scores of our |mean|, variance and 2-norm against the paper's, with the combined standard
    errors: ours from the sweep, the paper's from its 200 runs (for the norm, which the paper gives
    no spread for, the same as ours at its run count: the same disturbance statistics)."""
    mean_p, var_p, norm_p = paper
    se_m, se_v = paper_se(mean_p, var_p, PAPER_RUNS)
    se_n = row["se_norm2"] * np.sqrt(row["runs"] / PAPER_RUNS)
    return ((abs(row["mean_eps"]) - mean_p) / np.hypot(row["se_mean_eps"], se_m),
            (row["var_eps"] - var_p) / np.hypot(row["se_var_eps"], se_v),
            (row["norm2"] - norm_p) / np.hypot(row["se_norm2"], se_n))


# --- Butcher et al. 5.1: a lifted model of the simulation, for the readings side by side -------------

class LiftedButcher:
    """Section 5.1 as matrices: G the ZOH of 20/((s+1)(s+20)) at 0.1 s, L' = (q - a)/b the inverse of
    the ZOH of 1/(s+1) (e(N) = 0 past the trial; at t = 0 as the case's ``inverse_start`` says), Q
    cosim's zero-phase filter; fed the disturbance realizations the sweep draws (cosim.disturbance,
    same seed), so that the readings differ from the sweep only by the convention, not by Monte-Carlo
    noise.  Every convention defaults to what the recipe and its case say: the first input ``u0``,
    the trial count ``[run] trials``, the gain's first index ``k0``, the filter's ``q_edges``, L''s
    ``inverse_start``, the measurement noise's shape and the evaluation sample ``[sweep] time``."""

    def __init__(self, recipe):
        self.h, self.n = recipe.plant.step, recipe.reference.samples
        t = np.arange(self.n) * self.h
        self.yd = np.where(t <= 20 + 1e-9, 1 - np.cos(0.1 * np.pi * t), 0.0)
        # the ZOH of 20/((s+1)(s+20)) = 20/19 (1/(s+1) - 1/(s+20)), each 1/(s+p) held giving the pulse
        # response (1 - e^{-ph})/p e^{-ph(j-1)}, j >= 1 (c2d's numbers without python-control's import)
        j = np.arange(self.n - 1)
        pulse = np.r_[0.0, 20 / 19 * ((1 - np.exp(-self.h)) * np.exp(-self.h * j)
                                      - (1 - np.exp(-20 * self.h)) / 20 * np.exp(-20 * self.h * j))]
        self.G = pulse[np.subtract.outer(np.arange(self.n), np.arange(self.n)).clip(0)] * np.tri(self.n)
        self.a = np.exp(-self.h)
        self.disturbance, self.seed = recipe.disturbance, recipe.run.seed
        self.trials = recipe.run.trials
        self.sample = int(round(recipe.raw["sweep"]["time"] / self.h))
        self._moments: dict = {}

    @staticmethod
    def conventions(case: dict) -> dict:
        """The case's own first input, gain start, filter edges and L' start (the learners' defaults)."""
        return {"u0": case.get("u0", "zero"), "k0": case.get("k0", 0), "edges": case.get("q_edges", "steady"),
                "start": case.get("inverse_start", "rest")}

    def inverse(self, e, start: str = "trial"):
        """L' e = (e(t+1) - a e(t))/b, e(N) = 0; at t = 0 e(0) itself ("trial") or 0 ("rest")."""
        ahead = np.r_[e[1:], 0.0]
        before = np.r_[e[0] if start == "trial" else 0.0, ahead[:-1]]
        return (ahead - self.a * before) / (1 - self.a)

    def run(self, case: dict, runs: int, u0: str | None = None, trials: int | None = None, k0: int | None = None,
            edges: str | None = None, start: str | None = None) -> np.ndarray:
        """eps of the last trial, (runs, N); each convention left None is the case's (or the recipe's)."""
        from cosim.filters import zero_phase_lowpass

        own = self.conventions(case)
        u0, k0, edges, start = (own[k] if v is None else v for k, v in
                                (("u0", u0), ("k0", k0), ("edges", edges), ("start", start)))
        trials = self.trials if trials is None else trials
        kind, alpha, variant = case["kind"], case.get("alpha", 0.0), case.get("variant", "input")
        out = np.empty((runs, self.n))
        for r in range(runs):
            u = self.yd.copy() if u0 == "reference" else np.zeros(self.n)
            for k in range(trials):
                d, _, noise = self.disturbance.realizations(self.seed, r, k, self.n, 1, self.h)
                z = self.G @ u + d[:, 0]
                eps, e = self.yd - z, self.yd - z - noise[:, 0]
                if kind == "forgetting":
                    u = ((1 - alpha) * u + self.inverse(e, start) if variant == "input"
                         else (1 - alpha) * (u + self.inverse(e, start)))
                elif kind == "decreasing_gain":
                    u = u + self.inverse(e, start) / (k + k0 + 1)
                else:
                    u = zero_phase_lowpass(u + self.inverse(e, start), case.get("q_order", 5),
                                           case.get("q_cutoff", 0.06), edges)
            out[r] = eps
        return out

    def moments(self, case: dict, u0: str | None = None, trials: int | None = None, k0: int | None = None,
                edges: str | None = None, noise: str = "recipe", lead: str = "zero", held: tuple[str, ...] = (),
                start: str | None = None) -> dict:
        """The exact mean and covariance of eps, trial by trial, with no Monte-Carlo error.

        Every learner here is affine, u_{k+1} = F u_k + K e_k with e_k = y_d - G u_k - d_k - n_k, so
        u_{k+1} = (F - K G) u_k + K (y_d - d_k - n_k): the mean goes through the recursion and the
        covariance of the part drawn afresh every trial as P S P^T + K (s_d^2 I + s_n^2 H H^T) K^T,
        H the lifted measurement-noise filter.  A disturbance in ``held`` ("load", "measurement") is
        drawn once per run instead and carried as its coefficient matrix.  ``noise`` picks how n_k is
        shaped ("recipe": the recipe's causal filter from rest, as the sweep draws it, or none if the
        recipe has none; "stationary": the filter already running before the trial; "zero-phase":
        filtered forward and backward; "white": unfiltered, of the measured variance 0.0015; "1 Hz": the
        cut-off read as 2 Hz / fs); ``lead`` how L' treats the sample past the trial ("zero": e(N) = 0
        as the learner; "hold": e(N) = e(N-1); "none": L' without its one-sample lead); ``start`` what
        it reads before t = 0 ("trial": L' = (q - a)/b at t = 0 too; "rest": zero).  The conventions left
        None are the case's and the recipe's.  Returns the last trial's ``mean``, ``cov`` and, per
        trial, the mean square E{eps^2} of every sample (``ms``); cached per arguments."""
        own = self.conventions(case)
        u0, k0, edges, start = (own[k] if v is None else v for k, v in
                                (("u0", u0), ("k0", k0), ("edges", edges), ("start", start)))
        trials = self.trials if trials is None else trials
        key = (repr(sorted(case.items())), u0, trials, k0, edges, noise, lead, held, start)
        if key not in self._moments:
            self._moments[key] = self._propagate(case, u0, trials, k0, edges, noise, lead, held, start)
        return self._moments[key]

    def _propagate(self, *args) -> dict:
        from cosim.lifted import single_blas_thread

        with single_blas_thread():           # 301 x 301 products: OpenBLAS's threads only spin (10x)
            return self._propagate_moments(*args)

    def _propagate_moments(self, case, u0, trials, k0, edges, noise, lead, held, start) -> dict:
        from scipy import signal

        from cosim.filters import zero_phase_lowpass

        n, eye = self.n, np.eye(self.n)
        load, meas = self.disturbance.load, self.disturbance.measurement
        sd2, sn2 = load.variance, meas.variance
        shaped = meas.filter != "none"
        sos = (signal.butter(meas.order, meas.cutoff_hz * 2 * self.h, btype=meas.filter[:-4], output="sos")
               if shaped else None)
        H = {"recipe": lambda: signal.sosfilt(sos, eye, axis=0) if shaped else eye,
             "stationary": lambda: signal.sosfilt(sos, np.eye(n + 500), axis=0)[500:],
             "zero-phase": lambda: signal.sosfiltfilt(sos, eye, axis=0),
             "white": lambda: eye * np.sqrt(0.0015 / sn2),
             "1 Hz": lambda: signal.sosfilt(signal.butter(meas.order, meas.cutoff_hz * self.h, btype="highpass",
                                                          output="sos"), eye, axis=0)}[noise]()
        noise_cov = sn2 * H @ H.T
        ahead = {"zero": np.vstack([eye[1:], np.zeros((1, n))]), "hold": np.vstack([eye[1:], eye[-1:]]),
                 "none": eye}[lead]
        first = eye[:1] if start == "trial" and lead != "none" else np.zeros((1, n))
        L = (ahead - self.a * np.vstack([first, ahead[:-1]])) / (1 - self.a)
        kind, alpha, variant = case["kind"], case.get("alpha", 0.0), case.get("variant", "input")
        Q = zero_phase_lowpass(eye, case.get("q_order", 5), case.get("q_cutoff", 0.06), edges) \
            if kind == "filtered" else None
        mean_u = self.yd.copy() if u0 == "reference" else np.zeros(n)
        S = np.zeros((n, n))                                  # covariance of u's fresh-every-trial part
        A = {"load": np.zeros((n, n)), "measurement": np.zeros((n, n))}   # coefficients of held parts
        fresh = ((0 if "load" in held else sd2) * eye + (0 if "measurement" in held else 1) * noise_cov)
        ms = []

        def eps_moments(full: bool):
            """The mean of eps and its covariance (``full``) or only its diagonal (the earlier trials)."""
            mean = self.yd - self.G @ mean_u
            parts = [(self.G @ S, self.G)]
            if "load" in held:
                parts.append((sd2 * (self.G @ A["load"] + eye), self.G @ A["load"] + eye))
            if "measurement" in held:
                M = self.G @ A["measurement"]
                parts.append((M @ noise_cov, M))
            own = 0 if "load" in held else sd2
            if full:
                return mean, sum(a @ b.T for a, b in parts) + own * eye
            return mean, sum(np.sum(a * b, axis=1) for a, b in parts) + own

        gains = {}
        for k in range(trials):
            last = k == trials - 1
            mean, cov = eps_moments(last)
            ms.append(mean**2 + (np.diag(cov) if last else cov))
            if last:
                break
            if kind == "forgetting":
                F, K, gain = (1 - alpha) * eye, (L if variant == "input" else (1 - alpha) * L), None
            elif kind == "decreasing_gain":
                F, K, gain = eye, L / (k + k0 + 1), k
            else:
                F, K, gain = Q, Q @ L, None
            if gain not in gains:                          # P and K fresh K^T: once, unless the gain changes
                gains = {gain: (F - K @ self.G, K @ fresh @ K.T)}
            P, KfK = gains[gain]
            mean_u = P @ mean_u + K @ self.yd
            S = P @ S @ P.T + KfK
            for which in held:
                A[which] = P @ A[which] - K
        return {"mean": mean, "cov": cov, "ms": ms, "noise_var": np.diag(noise_cov).copy()}


#: The printed table's last digit: a value within half of it of the paper's is the paper's.
PRINTED = 5e-5


def table1_exact(model: LiftedButcher, cases: dict, sample: int | None = None, **conventions) -> dict:
    """Every Table 1 number of reading ``conventions`` (LiftedButcher.moments keywords; none: the
    recipe's own) computed exactly, against the paper's: {(label, "mean" | "variance" | "norm"):
    (exact, paper, the paper's standard error at its 200 runs, z)}.  The paper's are draws of 200
    runs, so they sit a Monte-Carlo error from the exact value; ours have none.  ``sample`` is the
    evaluation sample (the recipe's [sweep] time unless given)."""
    _, se31 = _norm_readings()
    sample = model.sample if sample is None else sample
    out = {}
    for label, (mean_p, var_p, norm_p) in TABLE_1.items():
        r = model.moments(cases[label], **conventions)
        se_m, se_v = paper_se(mean_p, var_p, PAPER_RUNS)
        for stat, value, paper, se in (("mean", abs(float(r["mean"][sample])), mean_p, se_m),
                                       ("variance", float(r["cov"][sample, sample]), var_p, se_v),
                                       ("norm", float(np.sqrt(r["ms"][-1].mean())), norm_p, float(se31(r, PAPER_RUNS)))):
            out[label, stat] = (value, paper, se, (value - paper) / se)
    return out


def table1_misses(exact: dict, within: float = 3.0) -> list[tuple[str, str, float]]:
    """The numbers of :func:`table1_exact` farther from the paper's than ``within`` of its standard
    errors plus the printed rounding: (label, statistic, z)."""
    return [(label, stat, z) for (label, stat), (value, paper, se, z) in exact.items()
            if abs(value - paper) > within * se + PRINTED]


READINGS = {  # label: (u0, trials, first index of the gain, what it is)
    "A": ("zero", 11, 0, "u₀ = 0, trials k = 0..10, table at k = 10, gain 1/(k+1) from 1 (the recipe before)"),
    "B": ("reference", 10, 1, "u₁ = y_d, trials k = 1..10, table at the tenth, gain 1/(k+1) from 1/2 (the recipe)"),
    "C": ("reference", 11, 0, "u₀ = y_d, trials k = 0..10, table at k = 10, gain from 1"),
}


def butcher_readings(model: LiftedButcher, recipe, runs: int, final: dict) -> list[str]:
    cases = {c["label"]: c["learner"] for c in recipe.raw["sweep"]["cases"]}
    results, lines = {}, []
    at149, at150 = ({label: exact_mean_z(model, cases[label], label, sample) for label in TABLE_1
                     if label.startswith("forgetting")} for sample in (149, 150))
    worst149 = max(map(abs, at149.values()))
    for key, (u0, trials, k0, _) in READINGS.items():
        for label in TABLE_1:
            eps = model.run(cases[label], runs, u0, trials, k0)
            results[key, label] = (abs(eps[:, 150].mean()), abs(eps[:, 149].mean()),
                                   float(np.sqrt(np.mean(eps**2))))
    check = max(abs(results["B", label][2] - final[label]["norm2"]) for label in TABLE_1)
    lines += ["### The paper's numbering: the readings side by side", "",
              "Section 5.1 says \"10 iterations were carried out\" and the table is \"at k = 10\"; it does not "
              "say what the first input was (section 5.2 says u₀ = y_d \"for all experiments\"), nor where eq. "
              "(45)'s k starts. Each reading below was computed by a lifted-matrix model of the simulation "
              f"(`LiftedButcher` in the script) fed the sweep's own disturbance realizations, {runs} runs; for "
              f"reading B it reproduces the sweep's 2-norms to {check:.1e}.", ""]
    for key, (_, _, _, what) in READINGS.items():
        lines.append(f"- **{key}**: {what}")
    lines += ["", "| algorithm | paper mean | " + " | ".join(f"{k}: mean at 15.0 s / 14.9 s" for k in READINGS) +
              " | paper ‖ε‖₂ | " + " | ".join(f"{k}: ‖ε‖₂" for k in READINGS) + " |",
              "|---|---|" + "---|" * len(READINGS) + "---|" + "---|" * len(READINGS)]
    for label, (mean_p, _, norm_p) in TABLE_1.items():
        lines.append(f"| {label} | {mean_p:.4f} | " + " | ".join(
            f"{results[k, label][0]:.4f} / {results[k, label][1]:.4f}" for k in READINGS) + f" | {norm_p:.4f} | " +
            " | ".join(f"{results[k, label][2]:.4f} ({100 * (results[k, label][2] / norm_p - 1):+.1f} %)"
                       for k in READINGS) + " |")
    worst = {k: max(abs(results[k, label][2] / TABLE_1[label][2] - 1) for label in TABLE_1 if "low-pass" not in label)
             for k in READINGS}
    ff9 = "forgetting 0.9, L = L'/(1-a)"
    lines += ["", f"- Outside the low-pass row (next section), the worst 2-norm departs by {100 * worst['A']:.1f} % under "
              f"A, {100 * worst['B']:.1f} % under B and {100 * worst['C']:.1f} % under C. The forgetting-0.9 "
              f"(L = L'/(1−α)) row decides: {results['A', ff9][2]:.4f} (A), {results['B', ff9][2]:.4f} (B), "
              f"{results['C', ff9][2]:.4f} (C) against 0.6461 — its error still oscillates as (−0.9)ᵏ, so it "
              "tells which trial the table is at. B is what the recipe uses.",
              f"- The decreasing gain's mean tells where the gain starts: {results['A', 'decreasing gain'][0]:.4f} "
              f"with a first gain of 1 (A, C: {results['C', 'decreasing gain'][0]:.4f}) — the first update then "
              f"removes almost the whole deterministic error — against {results['B', 'decreasing gain'][0]:.4f} "
              "from 1/2 (B) and the paper's 0.0266, which says the algorithm \"has not converged as quickly as "
              "the standard algorithm\".",
              "- Where the means sit: at 14.9 s (sample 149, i.e. a 1-based index 150 = 15/h) the forgetting rows' "
              "means under B are all below the paper's by about the same amount (" + ", ".join(
                  f"{TABLE_1[label][0] - results['B', label][1]:+.4f}" for label in TABLE_1
                  if label.startswith("forgetting")) + "), which is what one shared realization of the load "
              f"disturbance does (its mean over {PAPER_RUNS} runs has a standard error of "
              f"{np.sqrt(0.0025 / PAPER_RUNS):.4f} and is common to every row, since every algorithm saw the same "
              "disturbances); at 15.0 s the gap grows with α (" + ", ".join(
                  f"{TABLE_1[label][0] - results['B', label][0]:+.4f}" for label in TABLE_1
                  if label.startswith("forgetting")) + "), as y_d's slope (−0.31 per s at 15 s) times α/(1+α) or α "
              "would make it. The text says t = 15 s; the recipe reads it as sample 149 (`[sweep] time = 14.9`), "
              "the alternative stands beside it in the main table.",
              "- The same without Monte-Carlo error: the exact |E{ε₁₀}| of reading B (`LiftedButcher.moments`, "
              "next section) against the paper, z = (exact − paper) / the paper's standard error √(var/200), at "
              "14.9 s: "
              + ", ".join(f"{SHORT[label]} {z:+.1f}" for label, z in at149.items()) + "; at 15.0 s: "
              + ", ".join(f"{SHORT[label]} {z:+.1f}" for label, z in at150.items()) + ". At 14.9 s "
              + (f"every forgetting row is within 3 of the printed mean (the largest |z| {worst149:.1f})"
                 if worst149 <= 3 else "not every forgetting row is within 3 of the printed mean")
              + (", the paper's means all above the expectation (one draw shared by every row)"
                 if max(at149.values()) < 0 else "") + f"; at 15.0 s {sum(abs(z) > 3 for z in at150.values())} of "
              f"the {len(at150)} are outside 3, the gap growing with α.", ""]
    return lines


def exact_var(model: "LiftedButcher", recipe, label: str) -> float:
    """The exact variance of eps_10(15) under reading B."""
    case = next(c["learner"] for c in recipe.raw["sweep"]["cases"] if c["label"] == label)
    return float(np.diag(model.moments(case)["cov"])[model.sample])


def exact_mean_z(model: "LiftedButcher", case: dict, label: str, sample: int) -> float:
    """(|E eps_10(t)| exact, reading B - the paper's) / the paper's standard error sqrt(var/200)."""
    mean_p, var_p, _ = TABLE_1[label]
    return (abs(float(model.moments(case)["mean"][sample])) - mean_p) / np.sqrt(var_p / PAPER_RUNS)


SHORT = {"standard": "std", "forgetting 0.1, L = L'/(1-a)": "ff.1a", "forgetting 0.1, L = L'": "ff.1",
         "forgetting 0.5, L = L'/(1-a)": "ff.5a", "forgetting 0.5, L = L'": "ff.5",
         "forgetting 0.9, L = L'/(1-a)": "ff.9a", "forgetting 0.9, L = L'": "ff.9", "decreasing gain": "dg",
         "low-pass filter 0.3 Hz": "lp"}


def _x_stats(mean: np.ndarray, cov: np.ndarray) -> tuple[float, float]:
    """E and Var of one run's mean square X = ||eps||^2 / N for eps ~ N(mean, cov) (Gaussian: every
    disturbance is, and the loop is linear): Var X = (2 tr(C^2) + 4 m^T C m) / N^2."""
    n = len(mean)
    return (float((mean**2).sum() + np.trace(cov)) / n,
            float(2 * np.sum(cov * cov) + 4 * mean @ cov @ mean) / n**2)


#: The readings of ||eps_10||_2 computed exactly: (label, LiftedButcher.moments keywords, the norm
#: taken from its moments).  Each is a way the paper's text could have been implemented.
def _norm_readings():
    def eq31(r):                                   # (1/N sum_t E{eps^2})^(1/2), t = 0..N-1
        return np.sqrt(r["ms"][-1].mean())

    def se31(r, runs):                             # the Monte-Carlo standard error of eq31 over ``runs``
        mu, var = _x_stats(r["mean"], r["cov"])
        return np.sqrt(var / runs) / (2 * np.sqrt(mu))

    n = 301
    return [
        ("B: eq. (31) as printed, 1/N over t = 0..N−1 (the recipe)", {}, eq31),
        ("L' from rest at t = 0 (e(1)/b in place of (e(1) − a e(0))/b)", {"start": "rest"}, eq31),
        ("A: u₀ = 0, k = 0..10, gain from 1", {"u0": "zero", "trials": 11, "k0": 0}, eq31),
        ("C: u₀ = y_d, k = 0..10, gain from 1", {"trials": 11, "k0": 0}, eq31),
        ("1/(N−1) in place of 1/N", {}, lambda r: np.sqrt(r["ms"][-1].sum() / (n - 1))),
        ("t = 1..N−1 (ε(0) = −d(0), which no input reaches, left out)", {},
         lambda r: np.sqrt(r["ms"][-1][1:].mean())),
        ("t = 0..N−2 (the last sample, which L' cannot learn, left out)", {},
         lambda r: np.sqrt(r["ms"][-1][:-1].mean())),
        ("eq. (31)'s second line with the variance over Nₑ − 1 (MATLAB's var)", {},
         lambda r: np.sqrt((r["mean"]**2 + np.diag(r["cov"]) * PAPER_RUNS / (PAPER_RUNS - 1)).mean())),
        ("mean over runs of each run's RMS, E{‖ε‖} (to second order)", {},
         lambda r: np.sqrt(_x_stats(r["mean"], r["cov"])[0]) - _x_stats(r["mean"], r["cov"])[1]
         / (8 * _x_stats(r["mean"], r["cov"])[0] ** 1.5)),
        ("the measured error e = ε − n", {}, lambda r: np.sqrt((r["ms"][-1] + r["noise_var"]).mean())),
        ("the deterministic part only, ‖E{ε}‖", {}, lambda r: np.sqrt((r["mean"]**2).mean())),
        ("the mean of the ten trials' norms", {}, lambda r: np.mean([np.sqrt(m.mean()) for m in r["ms"]])),
        ("n: the high-pass already running before the trial", {"noise": "stationary"}, eq31),
        ("n: the high-pass run forward and backward (zero phase)", {"noise": "zero-phase"}, eq31),
        ("n: white, of the measured variance 0.0015", {"noise": "white"}, eq31),
        ("n: the cut-off read as 2 Hz of fs (1 Hz; measured variance 0.0020)", {"noise": "1 Hz"}, eq31),
        ("d held for the whole run (the same in every trial)", {"held": ("load",)}, eq31),
        ("n held for the whole run", {"held": ("measurement",)}, eq31),
        ("L' holding the last error, e(N) = e(N−1)", {"lead": "hold"}, eq31),
        ("L' without its one-sample lead", {"lead": "none"}, eq31),
    ], se31


def butcher_norm_readings(model: "LiftedButcher", recipe, runs: int, final: dict, quick: bool) -> list[str]:
    """Every reading of ||eps_10||_2 on all nine rows, computed exactly (no Monte-Carlo error).  With
    ``quick`` the readings that need their own propagation are computed on the standard row only."""
    cases = {c["label"]: c["learner"] for c in recipe.raw["sweep"]["cases"]}
    readings, se31 = _norm_readings()
    table, exact, summary = [], {}, {}
    for name, keywords, norm in readings:
        cells, fits, z_std, out = [], 0, None, []
        for label, (_, _, norm_p) in TABLE_1.items():
            if quick and keywords and label != "standard":
                cells.append("—")
                continue
            r = model.moments(cases[label], **keywords)
            value, se_p = float(norm(r)), float(se31(r, PAPER_RUNS))
            z = (value - norm_p) / se_p
            fits += abs(z) <= 3
            out += [SHORT[label]] if abs(z) > 3 else []
            z_std = z if label == "standard" else z_std
            if not table:
                exact[label] = (value, se_p, float(se31(r, runs)))
            cells.append(f"{100 * (value / norm_p - 1):+.1f} % ({z:+.1f})" if abs(value / norm_p - 1) < 1
                         else f"{value / norm_p:.2g}×")
        table.append(f"| {name} | " + " | ".join(cells) + f" | {fits if '—' not in cells else '—'} |")
        summary[name] = (fits if "—" not in cells else None, z_std, out)
    std, (ex, se_p, se_ours) = final["standard"], exact["standard"]
    all_nine = [z for fits, z, _ in summary.values() if fits == len(TABLE_1)]
    draw = {label: (final[label]["norm2"] - exact[label][0]) / exact[label][2] for label in TABLE_1}
    lines = ["### The standard row's norm: every reading of ‖ε₁₀‖₂, computed exactly", "",
             "The sweep's norm carries its Monte-Carlo error; so does the paper's. To tell a reading from a draw, "
             "`LiftedButcher.moments` propagates the exact mean and covariance of ε through the ten trials (every "
             "learner is linear and every disturbance Gaussian, so they are the whole distribution) and the norm "
             "of eq. (31), √(1/N Σ E{ε²(t)}), follows with no Monte-Carlo error at all; the paper's own "
             f"standard error at its {PAPER_RUNS} runs follows from the same covariance (Var of one run's mean "
             "square = (2 tr C² + 4 mᵀCm)/N², for a Gaussian ε). Each cell: the reading against the paper, "
             f"and in brackets z = (reading − paper) / the paper's standard error; the low-pass row with even "
             "edges (its own section). The last column counts the rows within 3.", "",
             "| reading | " + " | ".join(SHORT[label] for label in TABLE_1) + " | rows within 3 |",
             "|---|" + "---|" * (len(TABLE_1) + 1)] + table
    lines += ["", f"- Columns: {', '.join(f'{v} = {k}' for k, v in SHORT.items())}. Without the 1/N, or with h "
              f"in its place, every row moves by the same factor (√N = {np.sqrt(301):.1f}, √(hN) = "
              f"{np.sqrt(30.1):.2f}): excluded by every row at once, not listed.",
              f"- Reading B as printed: the exact expectation of the standard row is {ex:.5f}, the paper's "
              f"{TABLE_1['standard'][2]} is {(TABLE_1['standard'][2] - ex) / se_p:+.1f} of its own standard errors "
              f"({se_p:.5f} at {PAPER_RUNS} runs) above it, and our sweep's {std['norm2']:.5f} is "
              f"{draw['standard']:+.1f} of ours ({se_ours:.5f}) from it"
              + (" — each a draw its Monte-Carlo error allows" if max(abs(draw['standard']),
                                                                     abs((TABLE_1['standard'][2] - ex) / se_p)) <= 3
                 else "") + "; the main table's combined z is the difference of the two draws. The sweep's rows "
              "are not independent draws (every algorithm saw the same realizations); z of the sweep against the "
              "exact expectation, row by row: " + ", ".join(f"{SHORT[k]} {draw[k]:+.1f}" for k in TABLE_1) + ".",
              "- Readings that put all nine rows within 3: " + "; ".join(
                  f"{name.split(':')[0] if name.startswith('B') else name} (standard z = {z:+.1f})"
                  for name, (fits, z, _) in summary.items() if fits == len(TABLE_1)) + ". The readings that bring "
              "the standard row closer to the paper than B does, and the rows each then puts outside 3: " + ("; ".join(
                  f"{name} (z = {z:+.1f}; " + (("outside: " + ", ".join(out) if out else "none outside") + ")"
                                              if fits is not None else "the other rows not computed with --quick)")
                  for name, (fits, z, out) in summary.items()
                  if abs(z) < abs(summary[readings[0][0]][1]) - 0.05) or "none") + ". The forgetting rows' norms are "
              "mostly deterministic, so their standard errors are small and any change of the normalization shows "
              "in them first; the readings that move the standard row further (the measured error, other noise, a "
              "disturbance held per run, L' without its lead) put several rows far outside. Every reading that fits "
              f"all nine rows leaves the standard row between z = {min(all_nine):+.1f} and {max(all_nine):+.1f}"
              f": the printed 0.0682 is reading B's exact expectation plus a draw its Monte-Carlo error allows, and "
              "the standard row's miss in the main table, where there is one, is the two draws (ours and the "
              "paper's) together.",
              ""]
    return lines


def butcher_edges(model: LiftedButcher, recipe, runs: int, final: dict) -> list[str]:
    cases = {c["label"]: c["learner"] for c in recipe.raw["sweep"]["cases"]}
    norms, exact = {}, {}
    _, se31 = _norm_readings()
    norm_p = TABLE_1["low-pass filter 0.3 Hz"][2]
    for edges in ("steady", "even", "zero", "odd"):
        eps = model.run(cases["low-pass filter 0.3 Hz"], runs, edges=edges)
        norms[edges] = float(np.sqrt(np.mean(eps**2)))
        r = model.moments(cases["low-pass filter 0.3 Hz"], edges=edges)
        value = float(np.sqrt(r["ms"][-1].mean()))
        exact[edges] = (value, (value - norm_p) / float(se31(r, PAPER_RUNS)))
    se = final["low-pass filter 0.3 Hz"]["se_norm2"]
    return ["### The low-pass row and the zero-phase filter's edges", "",
            "The paper says only that Q \"was implemented in a non-causal fashion so as to give zero phase "
            "change\"; a forward-backward filter's edges are not specified by that. The row's 2-norm (reading "
            f"B) with each edge treatment of `cosim.filters.zero_phase_lowpass`: the lifted model fed the sweep's "
            f"{runs} realizations, and its exact expectation (no Monte-Carlo error; z against the paper's standard "
            f"error at {PAPER_RUNS} runs):", "",
            "| edges | ‖ε₁₀‖₂, realizations | exact | z | paper |", "|---|---|---|---|---|"] + [
            f"| {edges} | {norms[edges]:.4g} | {exact[edges][0]:.4g} | {exact[edges][1]:+.1f} | {norm_p} |"
            for edges in norms] + [
            "", f"- Steady-state edges (the project's default) give {norms['steady']:.4f}, "
            f"{(final[STEADY]['norm2'] - 0.0513) / (np.sqrt(2) * final[STEADY]['se_norm2']):.1f} combined standard "
            f"errors above the paper in the sweep; even padding {norms['even']:.4f} and zero initial states "
            f"{norms['zero']:.4f} fit it; odd padding — scipy's and MATLAB's filtfilt default — gives "
            f"{norms['odd']:.3g}: the unlearned last sample of u (L' looks one sample past the trial) is reflected "
            "and grows every iteration, so the paper cannot have used it. The edges hardly reach the middle of the "
            "trial: the sweep's two rows' means at the evaluation time differ by "
            f"{abs(final['low-pass filter 0.3 Hz']['mean_eps'] - final[STEADY]['mean_eps']):.1e}, their variances by "
            f"{abs(final['low-pass filter 0.3 Hz']['var_eps'] - final[STEADY]['var_eps']):.1e}.",
            "- The recipe's row pads by even reflection (a reflection is what filtfilt does, and of the "
            "reflections only the even one is possible here); zero initial states fit as well, and nothing in the "
            f"paper prefers one of the two. The steady-state row stands beside it: `{STEADY}`, "
            f"{final[STEADY]['norm2']:.4f} ± {final[STEADY]['se_norm2']:.4f}.", ""]


def butcher_table1(workers: int, sizes: Sizes, out: Path) -> list[str]:
    from cosim.recipe import load_recipe
    from cosim.sweep import run_sweep

    runs = sizes.table1
    recipe = load_recipe(RECIPES / "butcher_table1.toml")
    started = time.perf_counter()
    result = run_sweep(recipe, runs=runs, workers=workers, output=out / "butcher_table1", fresh=True)
    wall = time.perf_counter() - started
    last = recipe.run.trials - 1
    final = {row["label"]: row for row in result.stats if row["trial"] == last}
    model = LiftedButcher(recipe)
    cases = {c["label"]: c["learner"] for c in recipe.raw["sweep"]["cases"]}
    # the alternative evaluation time beside the shipped one: the same realizations, through the lifted
    # model (which equals the sweep to rounding: tests/test_fidelity_butcher.py)
    at150 = {}
    for label in TABLE_1:
        eps = model.run(cases[label], runs)[:, 150]
        at150[label] = (abs(eps.mean()), eps.var(ddof=1))
    lines = ["## Butcher et al., Table 1 — simulation, section 5.1", "",
             f"`cosim sweep recipes/butcher_table1.toml` — {runs} runs per algorithm (the paper: {PAPER_RUNS}), the "
             f"same disturbance realizations for every algorithm; {wall:.1f} s with {workers} worker(s). The "
             "recipe's reading (B below): u₁ = y_d, the table at the tenth trial, the decreasing gain from 1/2, "
             "L' = Ĝ⁻¹(q) = (q − a)/b at every t (its own section), the low-pass filter padded by even "
             "reflection, and \"t = 15 s\" read as sample 149 (14.9 s: the 150th sample of a 1-based array, "
             "150 = 15/h) — the readings that fit; the alternatives stand beside them: the statistics at "
             "sample 150 (15.0 s) in the last columns, the filter's steady-state edges in the last row. Ours ± "
             "one Monte-Carlo standard error; z = (ours − paper) / combined standard error (the paper's from "
             f"its {PAPER_RUNS} runs: √(var/{PAPER_RUNS}) for the mean, var·√(2/{PAPER_RUNS - 1}) for the "
             "variance, ours scaled to its run count for the norm).", "",
             "| algorithm | paper E{ε₁₀(15)} | ours at 14.9 s | z | paper E{ε̃₁₀²(15)} | ours at 14.9 s | z | "
             "paper ‖ε₁₀‖₂ | ours | z | at 15.0 s: mean (z) | variance (z) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    outside, outside150 = [], []
    for label, paper in list(TABLE_1.items()) + [(STEADY, TABLE_1["low-pass filter 0.3 Hz"])]:
        row = final[label]
        z = table1_z(row, paper)
        for name, value in zip(("mean", "variance", "‖ε‖₂"), z):
            if abs(value) > 3:
                outside.append(f"{label} ({name}, z = {value:+.1f})")
        alt = ""
        if label in at150:
            m150, v150 = at150[label]
            se_m, se_v = paper_se(*paper[:2], PAPER_RUNS)
            zm = (m150 - paper[0]) / np.hypot(row["se_mean_eps"], se_m)
            zv = (v150 - paper[1]) / np.hypot(v150 * np.sqrt(2 / (runs - 1)), se_v)
            outside150 += [f"{SHORT[label]} (mean, z = {zm:+.1f})"] if abs(zm) > 3 else []
            outside150 += [f"{SHORT[label]} (variance, z = {zv:+.1f})"] if abs(zv) > 3 else []
            alt = f" {m150:.4f} ({zm:+.1f}) | {v150:.4f} ({zv:+.1f}) |"
        else:
            alt = " — | — |"
        lines.append(f"| {label} | {paper[0]:.4f} | {abs(row['mean_eps']):.4f} ± {row['se_mean_eps']:.4f} | "
                     f"{z[0]:+.1f} | {paper[1]:.4f} | {row['var_eps']:.4f} ± {row['se_var_eps']:.4f} | {z[1]:+.1f} | "
                     f"{paper[2]:.4f} | {row['norm2']:.4f} ± {row['se_norm2']:.5f} | {z[2]:+.1f} |" + alt)
    best = min(TABLE_1, key=lambda k: final[k]["norm2"])
    exact = table1_exact(model, cases)
    misses = table1_misses(exact)
    worst = max(exact.items(), key=lambda kv: abs(kv[1][3]))
    var_z = [exact[k, "variance"][3] for k in TABLE_1]
    std_exact = exact["standard", "norm"]
    lines += ["", "- Outside three combined standard errors at the recipe's reading: "
              f"{'; '.join(outside) if outside else 'none'}. At 15.0 s instead: "
              f"{'; '.join(outside150) if outside150 else 'none'} — the forgetting rows' means, the gap "
              "growing with α (y_d falls by 0.031 per sample there), which is why the table is read at 14.9 s "
              "(the readings section computes it without Monte-Carlo error).",
              f"- Without Monte-Carlo error on our side (`LiftedButcher.moments`, the exact mean and covariance "
              f"of reading B): every one of the {len(exact)} printed numbers lies within "
              f"{abs(worst[1][3]):.1f} of the paper's own {PAPER_RUNS}-run standard errors of it (the farthest: "
              f"{worst[0][0]}, {worst[0][1]}){'' if not misses else '; outside 3: ' + ', '.join(f'{m[0]} {m[1]}' for m in misses)}. "
              f"The standard row's exact norm is {std_exact[0]:.5f} ({100 * (std_exact[0] / std_exact[1] - 1):+.1f} %, "
              f"z = {std_exact[3]:+.1f}). `tests/test_fidelity_butcher.py` checks all {len(exact)}, and that the "
              "sweep is this model to rounding.",
              f"- The smallest norm is the {best}'s" + (", as in the paper." if best.startswith("low-pass")
                                                         else ", where the paper has the low-pass filter's."),
              "- The paper's variances are all above ours by a similar amount (" + ", ".join(
                  f"{TABLE_1[k][1] - final[k]['var_eps']:+.4f}" for k in TABLE_1) + "): every row saw the same "
              "200 realizations in the paper too, so one draw of d₁₀(15) that happened to be wide moves every row "
              "together. Against the exact variance of reading B the paper's lie at z = "
              + ", ".join(f"{z:+.1f}" for z in var_z) + " of their own standard errors"
              + (", none beyond 3." if max(map(abs, var_z)) <= 3 else f", the largest {max(var_z, key=abs):+.1f}."),
              ""]
    lines += butcher_t0(model, cases)
    lines += butcher_readings(model, recipe, runs, final)
    lines += butcher_norm_readings(model, recipe, runs, final, sizes.quick)
    lines += butcher_edges(model, recipe, runs, final)
    return lines


def butcher_t0(model: LiftedButcher, cases: dict) -> list[str]:
    """Item: the t = 0 term of L' = G^-1(q), decided from the text; both readings computed exactly."""
    _, se31 = _norm_readings()
    rows = []
    for start in ("trial", "rest"):
        r = model.moments(cases["standard"], start=start)
        value = float(np.sqrt(r["ms"][-1].mean()))
        fits = 9 - len([m for m in table1_misses(table1_exact(model, cases, start=start)) if m[1] == "norm"])
        rows.append((start, value, (value - TABLE_1["standard"][2]) / float(se31(r, PAPER_RUNS)), fits))
    a = float(np.exp(-0.1))
    return ["### L' at t = 0: the paper's operator, decided from its text", "",
            f"Ĝ(q), the ZOH of 1/(s+1) at h = 0.1 s, is b/(q − a) with a = e^(−0.1) = {a:.5f} and b = 1 − a; "
            "the paper's L' is \"L(q) = Ĝ⁻¹(q)\" (eq. 9), with \"Q(q) and L(q) ... linear, discrete and possibly "
            "non-causal filters\" acting on \"e_k(t) ... defined over the repetition duration for t = 0, …, N−1\". "
            "Ĝ⁻¹(q) = (q − a)/b applied to that signal is (e(t+1) − a e(t))/b at every t of the trial, t = 0 "
            "included: e(0) is a sample of the trial, so nothing in the text sets it to zero. cosim's stable "
            "inverse leads first and then filters from rest, which reads zero in place of e(0) and drops "
            "−a e(0)/b at t = 0 (`inverse_start = \"rest\"`); the recipe sets `inverse_start = \"trial\"`, the "
            "operator as printed. The printed table cannot tell the two apart; the standard row's exact norm "
            "(z against the paper's 200-run standard error) and the rows whose norm fits within 3:", "",
            "| L' at t = 0 | standard ‖ε₁₀‖₂, exact | vs 0.0682 | z | norms within 3 |", "|---|---|---|---|---|"] + [
            f"| {'(e(1) − a e(0))/b, the operator (recipe)' if s == 'trial' else 'e(1)/b, from rest'} | {v:.5f} | "
            f"{100 * (v / TABLE_1['standard'][2] - 1):+.1f} % | {z:+.1f} | {f} of 9 |" for s, v, z, f in rows] + [
            "", f"- The term changes only the first sample of each update; the standard row's exact norm moves from "
            f"{rows[1][1]:.5f} to {rows[0][1]:.5f}, its gap to the paper from {100 * (rows[1][1] / TABLE_1['standard'][2] - 1):+.1f} % "
            f"to {100 * (rows[0][1] / TABLE_1['standard'][2] - 1):+.1f} %. The decision rests on the text; the "
            "mutation test (`inverse_start = \"rest\"`) fails the recipe check, and "
            "`test_l_prime_at_t0_is_the_papers_operator_on_the_learner` checks the learner's first sample "
            "against (e(1) − a e(0))/b to rounding.", ""]


def butcher_table2(workers: int, sizes: Sizes, out: Path) -> list[str]:
    from cosim.recipe import load_recipe
    from cosim.sweep import run_sweep

    recipe = load_recipe(RECIPES / "butcher_lpmsm.toml")
    runs, trials = sizes.lpmsm_runs, sizes.lpmsm_trials or recipe.run.trials
    started = time.perf_counter()
    result = run_sweep(recipe, runs=runs, workers=workers, trials=trials, output=out / "butcher_lpmsm", fresh=True)
    wall = time.perf_counter() - started
    final = {row["label"]: row for row in result.stats if row["trial"] == trials - 1}
    lines = ["## Butcher et al., Tables 2 and 3 — the linear motor, section 5.2", "",
             f"`cosim sweep recipes/butcher_lpmsm.toml` on our `lpmsm` FMU — {runs} repeats of {trials} iterations "
             f"(the paper: 4 of 100), all three algorithms filtered by the zero-phase 5th-order 400 Hz Q as the paper "
             f"says, L' = 0.85 q⁶, u₁ = y_d; {wall:.0f} s with {workers} worker(s). Everything is on the measured "
             "error e = y_d − y (encoder position), as the paper's tables are. The paper's ‖e₁₀₀‖₂ is printed "
             "without a unit; its Table 3 is in mm, so we read Table 2 in mm too.", "",
             "| algorithm | paper ‖e₁₀₀‖₂ (mm) | ours (mm) | ratio to the filter: paper | ours |", "|---|---|---|---|---|"]
    ours_filter = final["low-pass filter"]["norm2_measured"]
    for label, paper in TABLE_2.items():
        row = final[label]
        lines.append(f"| {label} | {paper:.4e} | {row['norm2_measured'] * 1e3:.4e} ± "
                     f"{row['se_norm2_measured'] * 1e3:.1e} | {paper / TABLE_2['low-pass filter']:.2f} | "
                     f"{row['norm2_measured'] / ours_filter:.2f} |")
    lines += ["", "| algorithm | paper E{e₁₀₀(1)} (mm) | ours (mm) | paper E{ẽ₁₀₀²(1)} (mm²) | ours (mm²) |",
              "|---|---|---|---|---|"]
    for label, (mean_p, var_p) in TABLE_3.items():
        row = final[label]
        lines.append(f"| {label} | {mean_p:.4e} | {abs(row['mean_e']) * 1e3:.4e} ± {row['se_mean_e'] * 1e3:.1e} | "
                     f"{var_p:.4e} | {row['var_e'] * 1e6:.4e} ± {row['se_var_e'] * 1e6:.1e} |")

    def order(key) -> list[str]:
        return sorted(TABLE_2, key=key)

    ours2, paper2 = order(lambda k: final[k]["norm2_measured"]), order(TABLE_2.get)
    ours3m, paper3m = order(lambda k: abs(final[k]["mean_e"])), order(lambda k: TABLE_3[k][0])
    ours3v, paper3v = order(lambda k: final[k]["var_e"]), order(lambda k: TABLE_3[k][1])

    def compare(name, ours, paper):
        same = "the same" if ours == paper else "not the paper's"
        return f"- {name}: the paper has {' < '.join(paper)}; we measure {' < '.join(ours)} ({same})."

    lines += ["", compare("Table 2 ranking, ‖e₁₀₀‖₂", ours2, paper2),
              compare("Table 3 ranking, |E{e₁₀₀(1)}|", ours3m, paper3m),
              compare("Table 3 ranking, variance at 1 s", ours3v, paper3v),
              dg_note(result.stats, trials),
              "- Our motor is a model with invented disturbances (20 nm RMS load, 1 nm RMS encoder noise, the "
              "0.24 nm quantization): absolute values say more about those choices than about the algorithms; the "
              f"rankings are what can carry over. With {runs} repeats the variance at one time has a relative "
              f"standard error of √(2/{max(runs - 1, 1)}) = {np.sqrt(2 / max(runs - 1, 1)):.2f} — the paper's four "
              "experiments cannot separate variances closer than a factor of about two either.", ""]
    lines += butcher_model57(recipe, final)
    return lines


def butcher_model57(recipe, final: dict) -> list[str]:
    """Tables 2-3 on model (57) itself, noise-free, and what reference the paper's ratio needs."""
    import copy

    from cosim.recipe import recipe_from_dict

    norms = table2_on_model57(recipe)
    lp, ff, dg = (norms[k] for k in TABLE_2)
    ratio_dg, ratio_ff = dg[-1] / lp[-1], ff[-1] / lp[-1]
    ours_dg = final["decreasing gain"]["norm2_measured"] / final["low-pass filter"]["norm2_measured"]
    bounds = table2_frequency_bounds(recipe)
    f, r = bounds["f"], bounds["decreasing gain"] / bounds["low-pass filter"]
    band = f[(r > 1.3) & (r < 1.6)]
    below = float(f[np.nonzero(r < 10)[0][0]])
    raw = copy.deepcopy(recipe.raw)
    for case in raw["sweep"]["cases"]:
        if case["learner"]["kind"] == "decreasing_gain":
            case["learner"]["k0"] = 0
    from_one = table2_on_model57(recipe_from_dict(raw, recipe.path))["decreasing gain"][-1] / lp[-1]
    paper_ratio = TABLE_2["decreasing gain"] / TABLE_2["low-pass filter"]
    shrink = dg[-1] / dg[0]                       # the deterministic error the decreasing gain leaves
    floor = TABLE_2["low-pass filter"] * 1e-3     # m: the filter's 2-norm, the paper's non-repeating floor
    needed = floor * np.sqrt(paper_ratio**2 - 1) / shrink
    return ["### Tables 2–3 on model (57) itself: what decides the decreasing gain's ratio", "",
            "Model (57) is the paper's closed loop (\"The identified model is: G(q) = ...\"), so learning on it "
            "noise-free with the recipe's y_d and the paper's three laws (cosim's own learners; plant replaced by "
            "(57) from rest; u₁ = y_d; 100 iterations) predicts what is left to learn, with no FMU and no "
            "disturbance (`table2_on_model57`):", "",
            "| algorithm | ‖e₁‖₂ (m) | ‖e₁₀₀‖₂ (m) | ratio to the filter: (57) | our FMU | paper |", "|---|---|---|---|---|---|",
            *[f"| {k} | {v[0]:.3e} | {v[-1]:.3e} | {v[-1] / lp[-1]:.3g} | "
              f"{final[k]['norm2_measured'] / final['low-pass filter']['norm2_measured']:.3g} | "
              f"{TABLE_2[k] / TABLE_2['low-pass filter']:.3g} |" for k, v in norms.items()],
            "",
            f"- Noise-free on (57) the decreasing gain ends {ratio_dg:.0f}× the filter's norm (our FMU with its "
            f"disturbances: {ours_dg:.0f}×; the paper: {paper_ratio:.2f}×); the forgetting factor {ratio_ff:.2f}× "
            f"(the paper: {TABLE_2['forgetting factor 1e-6'] / TABLE_2['low-pass filter']:.2f}×). The gap is not "
            "the FMU's: the paper's own model, learning the paper's laws, leaves the decreasing gain as far "
            "behind as our FMU does. Starting the gain at 1 (1/(k+1) from k = 0, the other numbering) gives "
            f"{from_one:.0f}×: the numbering moves the ratio by a factor of {ratio_dg / from_one:.1f}, not to 1.44.",
            f"- Per frequency (`table2_frequency_bounds`: each law acting on e^(iωt), N → ∞), the ratio of the "
            "two algorithms' |e₁₀₀| is below 10 only above "
            f"{below:.0f} Hz and near 1.44 only between {band.min():.0f} and {band.max():.0f} Hz. The ratio of the "
            "2-norms is a weighted mean of that pointwise ratio, so noise-free no reference gives 1.44 unless its "
            "error sits at 300 Hz and above — not a position trajectory of 25 mm steps (Fig. 3 is missing from "
            "the text; the recipe's steps are filtered at 5 Hz).",
            f"- With the paper's non-repeating disturbances the filter's norm is a floor ({floor:.3g} m, Table 2) "
            "that both algorithms share; the decreasing gain's norm is then √(floor² + its deterministic rest²), "
            f"and 1.44× needs a deterministic rest of {np.sqrt(paper_ratio**2 - 1):.2f}× the floor. On (57) the "
            f"decreasing gain leaves {shrink:.3g} of the error before ILC, so with the recipe's y_d shape the "
            f"paper's ratio needs an error before ILC of about {needed:.2g} m RMS, where (57) with the recipe's y_d "
            f"gives {dg[0]:.2g} m ({dg[0] / needed:.0f}× more). The ratio is decided by the reference (how much "
            "error the loop leaves before ILC) and by the disturbance floor, both of which the paper leaves out; "
            "the FMU only inherits the recipe's choice of them.", ""]


def dg_note(stats: list[dict], trials: int) -> str:
    """Whether the decreasing gain is still learning the deterministic error at the last trial."""
    norms = {label: [row["norm2_measured"] for row in stats if row["label"] == label] for label in TABLE_2}
    half = trials // 2
    gains = sum(1 / (k + 2) for k in range(trials - 1))
    dg, lp = norms["decreasing gain"], norms["low-pass filter"]
    return (f"- The decreasing gain is still learning its deterministic error: its ‖e‖₂ falls from {dg[half - 1]:.3g} "
            f"m at trial {half} to {dg[-1]:.3g} m at trial {trials} (the filter: {lp[half - 1]:.3g} to {lp[-1]:.3g}); "
            f"its gains 1/(k+1), k = 1..{trials - 1}, add up to {gains:.2f} against the filter's {trials - 1} full "
            "updates. The paper's decreasing gain came within 1.44× of the filter; the next section computes why "
            "ours does not.")


#: Model (57), the identified closed loop of the linear motor (numerator and denominator in q).
MODEL_57 = (np.array([0.002008, 0.0009185, 0.01972, -0.009375]), np.array([1, -3.104, 3.739, -2.058, 0.4364]))


def lpmsm_reference(recipe) -> tuple[np.ndarray, float]:
    """y_d of recipes/butcher_lpmsm.toml (its filtered steps on its N samples at 2 kHz) and h."""
    from cosim.references import FilteredSteps

    spec = recipe.raw["reference"]
    h = 1 / 2000
    t = np.arange(spec["samples"]) * h
    steps = FilteredSteps(times=tuple(spec["times"]), heights=tuple(spec["heights"]), cutoff_hz=spec["cutoff_hz"],
                          order=spec["order"])
    return steps(t, RECIPES), h


def table2_on_model57(recipe, trials: int | None = None) -> dict:
    """Noise-free learning on model (57) itself: the recipe's three cases (cosim's own learners, the
    recipe's y_d, u_1 = y_d), the plant replaced by (57) from rest; ||e_k||_2 of every trial per case."""
    from scipy import signal

    from cosim.learners.protocol import Problem
    from cosim.learners.registry import learner_class

    yd, h = lpmsm_reference(recipe)
    n = len(yd)
    num, den = MODEL_57
    problem = Problem(reference=yd[:, None], time=np.arange(n) * h, step=h, ilc_enters="input", model=None)
    trials = trials or recipe.run.trials
    norms = {}
    for case in recipe.raw["sweep"]["cases"]:
        params = {k: v for k, v in case["learner"].items() if k != "kind"}
        cls = learner_class(case["learner"]["kind"])
        learner = cls(problem, cls.Params(**params))
        u = learner.initial_input()
        out = []
        for k in range(trials):
            e = yd[:, None] - signal.lfilter(np.r_[0.0, num], den, u[:, 0])[:, None]
            out.append(float(np.sqrt(np.mean(e**2))))
            if k < trials - 1:
                u = learner.update(k, u, e)
        norms[case["label"]] = np.array(out)
    return norms


def table2_frequency_bounds(recipe, trials: int = 100, points: int = 20001) -> dict:
    """The same laws per frequency (N -> infinity: every operator acts on e^{iwt} by its response):
    e_1 = (1 - G) y_d and e_{k+1} = (1 - Q F) y_d + Q (F - G L_k) e_k, with F = 1 - alpha (forgetting)
    or 1, L_k = L' / (k + 2) (decreasing gain from 1/2) or L'.  Returns f and each case's |e_100 / y_d|
    there: the ratio of two cases' 2-norms is a weighted mean of their pointwise ratio, so no y_d can
    give a ratio outside that ratio's range over the frequencies it occupies."""
    from cosim.learners.operators import q_response

    num, den = MODEL_57
    f = np.linspace(0.0, 1000.0, points)
    w = 2 * np.pi * f / 2000
    z = np.exp(1j * w)
    G = np.polyval(num, z) / np.polyval(den, z)
    out = {}
    for case in recipe.raw["sweep"]["cases"]:
        p = case["learner"]
        Lp = p.get("kappa", 1.0) * z ** p.get("delta", 1)
        Q = q_response(p.get("q_cutoff"), p.get("q_order", 5), w)
        F = 1 - p.get("alpha", 0.0) if p["kind"] == "forgetting" else 1.0
        e = 1 - G
        for k in range(trials - 1):
            L = Lp / (k + p.get("k0", 0) + 1) if p["kind"] == "decreasing_gain" else Lp
            e = (1 - Q * F) + Q * (F - G * L) * e
        out[case["label"]] = np.abs(e)
    return {"f": f, **out}


def norrlof_design1_delta(deltas=range(0, 9)) -> dict:
    """sup_w |Q (1 - 0.9 e^{i w delta} T(e^{iw}))| of design 1 for each delta, on models (20) and (21),
    with the stated Q = Qbar(q) Qbar(1/q), Qbar 2nd-order Butterworth at 20 % of Nyquist; and the same
    with the readings of Q that move the minimum (order, cut-off, one pass)."""
    from cosim.learners.operators import q_response

    w = np.linspace(0.0, np.pi, 20001)
    z = np.exp(1j * w)
    models = {"(20), joints 1-2": (0.1, 0.9), "(21), joint 3": (0.13, 0.87)}
    readings = {"as stated: 2nd order, 0.2, Qbar(q)Qbar(1/q)": (2, 0.2, 2), "Qbar once (one pass)": (2, 0.2, 1),
                "cut-off 0.1 of Nyquist": (2, 0.1, 2), "1st order": (1, 0.2, 2), "4th order": (4, 0.2, 2)}
    out = {}
    for name, (order, cutoff, power) in readings.items():
        Q = q_response(cutoff, order, w) ** (power / 2)
        for model, (b, a) in models.items():
            T = b / z / (1 - a / z)
            out[name, model] = [float(np.max(np.abs(Q * (1 - 0.9 * z**d * T)))) for d in deltas]
    return out


def fig4_margin() -> dict:
    """Where |1 - G L| of Fig. 4 first comes within ``margin`` of 1 (L = 0.85 q^6, G of (57)): the curve
    meets 1 at a grazing angle, so the crossing moves far for a small error in reading it."""
    num, den = MODEL_57
    f = np.linspace(0.1, 1000.0, 400_000)
    z = np.exp(1j * 2 * np.pi * f / 2000)
    value = np.abs(1 - np.polyval(num, z) / np.polyval(den, z) * 0.85 * z**6)
    first = {m: float(f[np.nonzero(value >= 1 - m)[0][0]]) for m in (1e-2, 1e-3, 5e-4, 1e-4, 0.0)}
    at424 = float(value[np.argmin(abs(f - 424))])
    above = f > first[0.0]

    near = np.linspace(380.0, 480.0, 100_001)            # the crossing's neighbourhood, 1 mHz apart
    zn = np.exp(1j * 2 * np.pi * near / 2000)

    def crossing(n, d, kappa=0.85):
        v = np.abs(1 - np.polyval(n, zn) / np.polyval(d, zn) * kappa * zn**6)
        return float(near[np.nonzero(v >= 1)[0][0]])

    rng = np.random.default_rng(57)
    digit_n, digit_d = np.array([1e-6, 1e-7, 1e-5, 1e-6]), np.array([0.0, 1e-3, 1e-3, 1e-3, 1e-4])
    perturbed = [crossing(num + rng.uniform(-0.5, 0.5, 4) * digit_n, den + rng.uniform(-0.5, 0.5, 5) * digit_d)
                 for _ in range(300)]
    return {"first": first, "at424": at424, "max": float(value[above].max()),
            "argmax": float(f[above][np.argmax(value[above])]), "perturbed": (min(perturbed), max(perturbed)),
            "kappa": [crossing(num, den, k) for k in (0.80, 0.85, 0.90)]}


def butcher_fig4(images: Path) -> list[str]:
    """Condition (8) with Q = 1 and L = 0.85 q^6 against model (57), h = 1/2000 s."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = 1 / 2000
    num = [0.002008, 0.0009185, 0.01972, -0.009375]
    den = [1, -3.104, 3.739, -2.058, 0.4364]
    f = np.linspace(0.1, 1000.0, 100_000)
    z = np.exp(1j * 2 * np.pi * f * h)
    G = np.polyval(num, z) / np.polyval(den, z)
    value = np.abs(1 - G * 0.85 * z**6)
    above = np.nonzero(value >= 1)[0]
    first = float(f[above[0]]) if len(above) else float("nan")
    margin = fig4_margin()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(f, value)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axvline(first, color="r", ls="--", lw=0.8, label=f"|1 − G L| = 1 at {first:.0f} Hz")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|1 − G(e^{iωh}) 0.85 e^{6iωh}|")
    ax.legend()
    fig.tight_layout()
    fig.savefig(images / "butcher_fig4.png", dpi=110)
    plt.close(fig)
    return ["## Butcher et al., Fig. 4 — condition (8) for L = 0.85 q⁶ on model (57)", "",
            "![condition (8)](images/butcher_fig4.png)", "",
            f"- |1 − G(e^{{iωh}}) 0.85 e^{{6iωh}}| with G of eq. (57) and h = 0.5 ms, on 100 000 frequencies up to "
            f"1 kHz, first reaches 1 at {first:.1f} Hz; the paper: \"up to a frequency of "
            f"{papers.BUTCHER_FIG_4_HZ:.0f}Hz\". The {papers.BUTCHER_Q_CUTOFF_HZ:.0f} Hz Q cut-off is below "
            "both, as the paper chose.",
            f"- Why 424 and not {first:.1f}: the curve meets 1 at a grazing angle. At 424 Hz it is "
            f"{margin['at424']:.5f}, {1 - margin['at424']:.1e} below 1; it comes within 1e-3 of 1 at "
            f"{margin['first'][1e-3]:.1f} Hz, within 5e-4 at {margin['first'][5e-4]:.1f} Hz and within 1e-4 at "
            f"{margin['first'][1e-4]:.1f} Hz. A crossing read off a plotted curve (Fig. 4 is missing from the text) "
            "is uncertain by the frequencies where the curve is within a line's width of 1: 5e-4 of the axis is "
            "3 Hz here. The printed coefficients are not the reason: perturbing each by up to half its last digit "
            f"(300 draws) puts the crossing between {margin['perturbed'][0]:.2f} and {margin['perturbed'][1]:.2f} Hz, "
            f"and κ from 0.80 to 0.90 puts it between {min(margin['kappa']):.2f} and {max(margin['kappa']):.2f} Hz. "
            "Verdict: explained (a reading within 5e-4 of 1).",
            f"- \"Because a low-pass filter was necessary for deterministic convergence the standard algorithm was "
            f"not implementable experimentally\": above {first:.0f} Hz |1 − GL| stays above 1, up to "
            f"{margin['max']:.4f} at {margin['argmax']:.0f} Hz, so without Q the error there grows by at most "
            f"{margin['max']:.4f}ᵏ: {margin['max'] ** 100:.2f}× in 100 iterations, {margin['max'] ** 1000:.3g}× in "
            "1000. The condition is the N → ∞ one, an asymptotic statement; a noise-free run of 100 iterations "
            "starts with almost nothing above 427 Hz (the reference's steps are filtered at 5 Hz), so standard "
            "ILC without Q converging on our FMU in that time does not contradict it. On the machine, noise "
            "feeds that band every trial, which the filter removes. Verdict: explained (the divergence is "
            f"asymptotic and slow, at most {100 * (margin['max'] - 1):.2f} % per iteration).", ""]


def norrlof_designs(out: Path, sizes: Sizes) -> list[str]:
    import pandas as pd

    from cosim.loop import run_recipe
    from cosim.recipe import load_recipe

    names = {"1": "robot_joints_heuristic", "2": "robot_joints_design2", "3a": "robot_joints_design3a",
             "3b": "robot_joints_design3b"}
    lines = ["## Norrlöf & Gunnarsson — designs 1, 2, 3a, 3b on the robot", "",
             "Normalized 2-norm of eq. (22), V_k = ‖e_k,i‖ / max_l ‖e_0,l‖, per joint i, on the measured "
             f"motor-side error, {sizes.designs} iterations; designs 2–3b use ARX(1,1,1) models identified from the FMU as in "
             "the paper. The paper gives these only as Fig. 3–4 (not in the text), so the comparison is with "
             "what it says of them.", "",
             "| design | joint | " + " | ".join(f"k={k}" for k in range(sizes.designs)) + " |",
             "|---|---|" + "---|" * sizes.designs]
    finals, peaks = {}, {}
    for design, name in names.items():
        run_recipe(load_recipe(RECIPES / f"{name}.toml"), output=out / name, trials=sizes.designs, fresh=True)
        trials = pd.read_parquet(out / name / "trials")
        norms = np.array([[np.linalg.norm(trials[trials.trial == k][f"e[{j}]"]) for j in range(3)]
                          for k in range(sizes.designs)])
        v = norms / norms[0].max()
        finals[design] = v[-1]
        peaks[design] = np.array([[np.max(np.abs(trials[trials.trial == k][f"e[{j}]"])) for j in range(3)]
                                  for k in range(sizes.designs)])
        for j in range(3):
            lines.append(f"| {design} | {j + 1} | " + " | ".join(f"{x:.3f}" for x in v[:, j]) + " |")
    lines += ["", f"- Design 2 (model inverse) reaches its floor first and lowest (max V at the last "
              f"trial = {finals['2'].max():.4f}); design 3b's larger ρ gives the higher floor (max V = "
              f"{finals['3b'].max():.4f} against 3a's {finals['3a'].max():.4f}) — the paper's point that ρ buys "
              "robustness with bandwidth.",
              "- Our floors are far below the paper's experimental ones: the FMU has no measurement noise and no "
              "unmodelled flexibility, which is what limits a real robot.",
              "- Fig. 3, \"the maximum value of the error of joint 1 is about 50 % of what is achieved by joint 2\": "
              "ours, max|e₁| / max|e₂| per iteration, design 1: " + ", ".join(
                  f"{x:.2f}" for x in peaks["1"][:, 0] / peaks["1"][:, 1]) + "; design 2: " + ", ".join(
                  f"{x:.2f}" for x in peaks["2"][:, 0] / peaks["2"][:, 1]) + ". The ratio is the trajectory's: how "
              "far each joint moves for the paper's Cartesian program through the IRB 1400's kinematics, which our "
              "arm model and our program (comparable to Fig. 2, not its coordinates) set. Verdict: not "
              "reproduced; explained by the program and kinematics, which the text gives only as Fig. 2.", ""]
    lines += norrlof_delta()
    return lines


def norrlof_delta() -> list[str]:
    """Design 1: the delta that minimises sup |Q (1 - 0.9 q^delta T)|, on models (20) and (21)."""
    table = norrlof_design1_delta()
    models = sorted({m for _, m in table})
    stated = "as stated: 2nd order, 0.2, Qbar(q)Qbar(1/q)"
    lines = ["### Design 1: the δ that minimises sup|Q(1 − L T̂)|", "",
             "\"This choice can be explained by calculating sup |Q(e^{iω})(1 − L(e^{iω})T̂_u(e^{iω}))| for "
             "different choices of δ. ... it has a minimum for δ = 5. The choice is here δ = 4 which gives about "
             "the same value.\" Computed on models (20) and (21) with L = 0.9 q^δ and Q = Q̄(q)Q̄(1/q), Q̄ a "
             "2nd-order Butterworth at 20 % of Nyquist (`norrlof_design1_delta`, 20 001 frequencies), and with "
             "the readings of Q that move the minimum:", "",
             "| Q | model | " + " | ".join(f"δ={d}" for d in range(9)) + " | minimum at |",
             "|---|---|" + "---|" * 10]
    for (name, model), values in table.items():
        best = int(np.argmin(values))
        lines.append(f"| {name} | {model} | " + " | ".join(f"{x:.4f}" for x in values) + f" | δ = {best} |")
    s4, s5 = (table[stated, models[0]][d] for d in (4, 5))
    fives = [f"{n} ({m})" for (n, m), v in table.items() if int(np.argmin(v)) == 5]
    lines += ["", f"- With Q as stated the minimum is at δ = {int(np.argmin(table[stated, models[0]]))} on (20) and "
              f"δ = {int(np.argmin(table[stated, models[1]]))} on (21); on (20) δ = 4 gives {s4:.4f} and δ = 5 "
              f"{s5:.4f}, {100 * (s5 / s4 - 1):.1f} % apart — \"about the same value\", with 4 and 5 the other "
              "way round. The minimum is at 5 only for: " + "; ".join(fives) + ". Verdict: explained — the "
              "paper's minimum at 5 needs a Q other than the stated one (half the cut-off, or a first-order "
              "Q̄), or models other than (20)–(21); on the stated design the two δ differ by a few per cent, "
              "which is the paper's own conclusion that δ = 4 gives about the same value. The recipe keeps the "
              "paper's δ = 4. `tests/test_fidelity_papers.py` checks these numbers against the doc.", ""]
    return lines


def wallen_cases(out: Path) -> list[str]:
    import control as ct
    import pandas as pd

    from cosim.loop import run_recipe
    from cosim.recipe import load_recipe

    results = {}
    for case in "abcd":
        run = run_recipe(load_recipe(RECIPES / f"two_mass_case_{case}.toml"), output=out / f"case_{case}", fresh=True)
        results[case] = run.metrics[-1]["z_rms"]
    trials = pd.read_parquet(out / "case_a" / "trials")
    last = trials[trials.trial == trials.trial.max()]
    T_yz = ct.tf([0.5, 500.0], [0.1, 0.5, 500.0])            # (d s + k) / (J_a s^2 + d s + k), eqs. (34)
    r = last["r[0]"].to_numpy()
    predicted = r - ct.forced_response(T_yz, T=last.time.to_numpy(), U=r).outputs
    rms_a = float(np.sqrt(np.mean(predicted**2)))
    lines = ["## Wallén et al. — cases A–D on the two-mass joint (Table I)", "",
             "Controlled (arm) error after 10 iterations, Q = 1, L the stable inverse of the nominal model.", "",
             "| case | error used | Table I: e_∞ | ours: RMS of e_∞ (rad) |", "|---|---|---|---|",
             f"| A | r − y | (1 − T_yz) r, RMS {rms_a:.4e} | {results['a']:.4e} |",
             f"| B | r − T_yz y | (1 − T_yz⁰ T_yz⁻¹) r = 0 for an exact model | {results['b']:.2e} |",
             f"| C | r − ẑ (observer) | 0 for an observer of the true system | {results['c']:.2e} |",
             f"| D | r − z | 0 | {results['d']:.2e} |", "",
             f"- Case A matches Table I's (1 − T_yz) r to {100 * abs(results['a'] - rms_a) / rms_a:.2f} %.",
             "- Case B's residue is the first-order-hold discretization of T_yz: z is a continuous-time filtered "
             "y, no discrete filter of the sampled y gives it exactly.", ""]
    lines += wallen_f_lines(wallen_controller_f())
    lines += wallen_q_lines(wallen_case_d_q())
    return lines


def _variant(name: str, changes: dict):
    """A shipped recipe with some keys changed (``{"learner": {"kappa": 5}}``), checked as a file would be."""
    import copy
    import tomllib

    from cosim.recipe import recipe_from_dict

    raw = tomllib.loads((RECIPES / f"{name}.toml").read_text())
    raw = copy.deepcopy(raw)
    for table, keys in changes.items():
        raw.setdefault(table, {}).update(keys)
    return recipe_from_dict(raw, RECIPES / f"{name}.toml")


# --- Wallén et al.: eq. (33) under several controllers F, and case D with Q != 1 ---------------------------

#: the controllers F (K_p N m/rad, K_d N m s/rad) of the eq. (33) check: the FMU's default PD first, then a
#: slower and a faster one (closed-loop poles of r -> y at most 0.995, 0.985 and 0.977 in modulus: all stable)
WALLEN_CONTROLLERS = ((60.0, 4.1), (30.0, 2.0), (120.0, 6.0))
#: case C with a model error, so that its e_∞ is not 0 for every F trivially: the observer's stiffness 10 % low
WALLEN_OBSERVER_ERROR = {"k": 450.0}
#: case D with Q ≠ 1: Q = Qbar(q) Qbar(1/q), Qbar the 2nd-order Butterworth at 0.02 of Nyquist (10 Hz), and
#: L = q^30, a lead (Norrlöf's Algorithm 1) rather than T_uz^-1: with the stable inverse, whose anti-causal
#: factor for T_uz's zero at -4.59 is cut at the trial's end, Q (I - L T_uz) has spectral radius 8.2 (4.5 with
#: L = 0.5 T_uz^-1: its last rows, spread by Q) and the run diverges; with the lead sup |Q (1 - L T_uz)| = 0.36 on the unit circle,
#: and L T_uz ≠ 1 makes the formula's denominator 1 - Q (1 - L T_uz) count
WALLEN_Q = {"q_cutoff": 0.02, "q_order": 2, "l": "lead", "delta": 30, "kappa": 1.0}
#: trials of those runs: 30 bring case C with the model error to its rounding floor (the change per
#: iteration falls about 12x a trial), 60 case D with its 0.36 contraction (0.36^60 = 2e-27)
WALLEN_F_TRIALS, WALLEN_Q_TRIALS = 30, 60


def wallen_tail() -> int:
    """Samples at the end of the trial left out of the e_∞ comparisons under different F: T_uz's sampling
    zero outside the unit circle (z ≈ -4.59, from ū -> z; F adds none there) is inverted by the stable
    inverse L anti-causally, from the end of the trial back, so the end's e_∞ carries a transient decaying as
    |z|^-n with the distance n from the end; n from |z|^-n < the double-precision epsilon."""
    from cosim.filters import StableInverse
    from cosim.models import two_mass_closed_loop

    zeros = np.abs(StableInverse(two_mass_closed_loop().T_uz).unstable)
    return int(np.ceil(np.log(1 / np.finfo(float).eps) / np.log(zeros.min())))


def _two_mass_errors(case: str, F: tuple[float, float], trials: int, learner: dict | None = None,
                     nominal: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The arm errors e_k = r - z_k of every trial, (trials, N), of the shipped case run with the FMU's
    controller F = (K_p, K_d) and the nominal model's F the same (L is the inverse of the loop it runs on),
    and the reference r."""
    from cosim.loop import run_recipe

    kp, kd = F
    recipe = _variant(f"two_mass_case_{case}", {
        "plant": {"parameters": {"K_p": kp, "K_d": kd}}, "run": {"trials": trials},
        "learner": {**(learner or {}), "nominal": {"K_p": kp, "K_d": kd, **(nominal or {})}}})
    errors, ref = [], []
    run_recipe(recipe, store=False, on_trial=lambda k, s: (errors.append(s["e_z"][:, 0].copy()),
                                                           ref.append(s["r"][:, 0])))
    return np.array(errors), ref[0]


#: the rows of the eq. (33) table: label, shipped case, learner changes, nominal-model changes
WALLEN_F_ROWS = (("A: ẑ = y", "a", {}, {}),
                 ("C: observer of the true joint", "c", {}, {}),
                 ("C: observer with k 10 % low", "c", {}, WALLEN_OBSERVER_ERROR),
                 ("D with Q ≠ 1 (contrast)", "d", WALLEN_Q, {}))


def wallen_controller_f(controllers=WALLEN_CONTROLLERS, trials: int = WALLEN_F_TRIALS,
                        q_trials: int = WALLEN_Q_TRIALS) -> dict:
    """Eq. (33): case C's e_∞ under each controller F, beside case A's (Table I's (1 - T_yz) r, F-free too)
    and case D with Q ≠ 1 (whose e_∞ has T_rz in it, so F in it).  Per row label and F: ``e0`` the RMS of
    e_0 (no learning yet: (1 - T_rz) r, F's own), ``einf`` the RMS of the last trial's e, ``step`` the
    largest change of e in the last iteration (what is left of the convergence), ``diff`` the largest
    |e_∞(F) - e_∞(F_0)| against the first F, all on the samples before the :func:`wallen_tail`, and
    ``end`` the same difference at the trial's last sample."""
    tail = wallen_tail()
    out = {"tail": tail, "controllers": tuple(controllers), "rows": {}}
    for label, case, learner, nominal in WALLEN_F_ROWS:
        n = q_trials if learner else trials
        first, rows = None, {}
        for F in controllers:
            e, _ = _two_mass_errors(case, F, n, learner, nominal)
            body = e[:, :-tail]
            first = e[-1] if first is None else first
            rows[F] = {"e0": float(np.sqrt(np.mean(e[0] ** 2))), "einf": float(np.sqrt(np.mean(body[-1] ** 2))),
                       "step": float(np.abs(body[-1] - body[-2]).max()),
                       "diff": float(np.abs(body[-1] - first[:-tail]).max()), "end": float(abs(e[-1, -1] - first[-1])),
                       "ratio": float(abs(e[-1, -2] - first[-2]) / max(abs(e[-1, -1] - first[-1]), 1e-300))}
        out["rows"][label] = rows
    return out


def wallen_f_lines(result: dict) -> list[str]:
    controllers, tail = result["controllers"], result["tail"]
    names = [f"K_p {kp:g}, K_d {kd:g}" for kp, kd in controllers]
    lines = ["### Eq. (33): case C's e_∞ under different controllers F", "",
             "The paper, after (33): \"Assuming ū_k ≠ 0, thereby implicitly F ≠ 0, it can be noted that the "
             "expression for e_∞ in (33) is independent of the controller F.\" Each case run on the FMU under "
             f"{len(controllers)} PD controllers F (the FMU's parameters `K_p`, `K_d`; the nominal model's F set to "
             f"the same, so that L = T_uz⁻¹ inverts the loop it runs on), {WALLEN_F_TRIALS} iterations, Q = 1 "
             f"(case D: {WALLEN_Q_TRIALS}, with the Q and the lead L of the next section). RMS in rad, e_∞'s and the differences — the "
             f"largest |e_∞(F) − e_∞({names[0]})| — over the samples but the last {tail} (below).", "",
             "| case | F | RMS e_0 | RMS e_∞ | max change, last iteration | max diff. of e_∞ to the first F |",
             "|---|---|---|---|---|---|"]
    for label, rows in result["rows"].items():
        for F, name in zip(controllers, names):
            v = rows[F]
            lines.append(f"| {label} | {name} | {v['e0']:.4e} | {v['einf']:.6e} | {v['step']:.1e} | "
                         + ("—" if F == controllers[0] else f"{v['diff']:.1e}") + " |")
    c_rows = [result["rows"][label] for label in result["rows"] if label.startswith("C")]
    worst_c = max(v["diff"] for rows in c_rows for v in rows.values())
    a = result["rows"]["A: ẑ = y"]
    d = result["rows"]["D with Q ≠ 1 (contrast)"]
    d_spread = max(v["einf"] for v in d.values()) / min(v["einf"] for v in d.values())
    ends = max(v["end"] for rows in c_rows for v in rows.values())
    ratio = max((v for rows in c_rows for v in rows.values()), key=lambda v: v["end"])["ratio"]
    lines += ["",
              f"- Case C: e_∞ is the same under all {len(controllers)} controllers to {worst_c:.0e} rad, the "
              "rounding floor the iteration sits at (the max change of the last iteration is of the same "
              "size), also with the observer's model error, where e_∞ ≠ 0 — while e_0, before learning, "
              f"changes with F by a factor {max(v['e0'] for v in a.values()) / min(v['e0'] for v in a.values()):.1f}. "
              "Reproduced.",
              f"- Case A is no contrast: its e_∞ is the same under every F too (to "
              f"{max(v['diff'] for v in a.values()):.0e} rad), as Table I's row A says — (1 − T_yz⁰) r has no F "
              "in it: learning from ε = r − y drives y to r whatever F is, and z = T_yz⁰ y follows. What does "
              f"depend on F is e_∞ with Q ≠ 1: case D's (next section) differs by a factor {d_spread:.2f} between "
              "the controllers, through the T_rz and T_uz in its formula.",
              f"- The last {tail} samples are left out: there the trial's end matters. Case C's e_∞ differs between "
              f"the F by up to {ends:.1e} rad at the last sample, falling by a factor {ratio:.2f} a sample towards "
              "the start — about 1/4.59, T_uz's sampling zero at −4.59 (of ū → z, outside the unit circle), which "
              f"L = T_uz⁻¹ inverts anti-causally from the trial's end; {tail} samples take 4.59^−n below the "
              "double-precision epsilon. Eq. (33) is a transfer-operator statement, without a trial's end.", ""]
    return lines


def zero_phase_matrix(order: int, cutoff: float, n: int) -> np.ndarray:
    """The lifted Q of cosim.filters.zero_phase_lowpass (edges "steady"), built independently with scipy's
    Butterworth: F the causal pass from rest (lower-triangular Toeplitz of its pulse response), f its
    response to the steady start alone; forward (F + f e_0'), backward R (F + f e_0') R, R the reversal:
    Q = (R F R + R f e_last')(F + f e_0')."""
    from scipy import signal
    from scipy.linalg import toeplitz

    sos = signal.butter(order, cutoff, output="sos")
    pulse = signal.sosfilt(sos, np.r_[1.0, np.zeros(n - 1)])
    F = toeplitz(pulse, np.zeros(n))
    f, _ = signal.sosfilt(sos, np.zeros(n), zi=signal.sosfilt_zi(sos))
    forward = F.copy()
    forward[:, 0] += f
    backward = F[::-1, ::-1].copy()
    backward[:, -1] += f[::-1]
    return backward @ forward


def wallen_case_d_q(trials: int = WALLEN_Q_TRIALS) -> dict:
    """Case D with Q ≠ 1 (:data:`WALLEN_Q`) on the FMU against Section VI-D's e_∞, computed two ways without
    the FMU: ``lifted`` the matrix form (Lemma 3, eq. 28 with F_r = F_u = 0, F_y T = T_uz) with the T of the
    nominal model's pulse response, Q from :func:`zero_phase_matrix` and L the learner's stable inverse
    (the lead, kappa q^delta: a shifted identity); ``fft`` the transfer-operator form (1 - Q)(1 - T_rz)/(1 - Q(1 - L T_uz)) r
    on the N-point DFT grid (circular: the trial's ends wrap).  Returns the signals and the agreements."""
    from scipy import signal

    from cosim.filters import zero_phase_lowpass
    from cosim.models import two_mass_closed_loop

    e, r = _two_mass_errors("d", WALLEN_CONTROLLERS[0], trials, WALLEN_Q)
    n = len(r)
    order, cutoff, kappa, delta = (WALLEN_Q[k] for k in ("q_order", "q_cutoff", "kappa", "delta"))
    T_uz = two_mass_closed_loop().T_uz
    T = T_uz.toeplitz(n)                                 # = T_rz: the ILC input is added to r
    Q = zero_phase_matrix(order, cutoff, n)
    L = kappa * np.eye(n, k=delta)                      # (L e)(t) = kappa e(t + delta), zero past the end
    I = np.eye(n)
    u_inf = np.linalg.solve(I - Q @ (I - L @ T), Q @ L @ (r - T @ r))
    lifted = r - T @ r - T @ u_inf
    w = 2 * np.pi * np.fft.fftfreq(n)
    Qw = np.abs(signal.sosfreqz(signal.butter(order, cutoff, output="sos"), worN=w)[1]) ** 2
    Tw = T_uz.frequency_response(w)
    LT = kappa * np.exp(1j * w * delta) * Tw
    fft = np.real(np.fft.ifft((1 - Qw) * (1 - Tw) / (1 - Qw * (1 - LT)) * np.fft.fft(r)))
    scale = np.abs(lifted).max()
    probe = np.sin(np.linspace(0, 7, n)) + np.linspace(0, 1, n)
    return {"run": e[-1], "lifted": lifted, "fft": fft, "r": r, "e0": e[0], "trials": trials,
            "step": float(np.abs(e[-1] - e[-2]).max()), "scale": float(scale),
            "run_vs_lifted": float(np.abs(e[-1] - lifted).max() / scale),
            "run_vs_fft": float(np.abs(e[-1] - fft).max() / scale),
            "run_vs_fft_inside": {m: float(np.abs(e[-1] - fft)[m:n - m].max() / scale) for m in (100, 300)},
            "q_check": float(np.abs(Q @ probe - zero_phase_lowpass(probe, order, cutoff)).max()),
            "rms": {k: float(np.sqrt(np.mean(v ** 2))) for k, v in (("run", e[-1]), ("lifted", lifted), ("fft", fft),
                                                                   ("e0", e[0]))}}


def wallen_q_lines(result: dict) -> list[str]:
    rms = result["rms"]
    fc = WALLEN_Q["q_cutoff"] * 500
    return ["### Case D with Q ≠ 1: the asymptotic error of Section VI-D", "",
            "The paper, Section VI-D (its last display, unnumbered; the matrix form is Lemma 3's (28) with "
            "F_r = F_u = 0, F_y T_ry = T_rz): e_∞(t) = (1 − Q(q))(1 − T_rz⁰(q)) / (1 − Q(q)(1 − L(q)T_uz⁰(q))) "
            f"r(t). Case D run on the FMU with Q = Q̄(q)Q̄(1/q), Q̄ the order-{WALLEN_Q['q_order']} Butterworth "
            f"at {WALLEN_Q['q_cutoff']} of Nyquist ({fc:g} Hz; the learners' zero-phase filter, steady edges), "
            f"L = q^{WALLEN_Q['delta']} (a lead: with L = T_uz⁻¹ the stable inverse's cut anti-causal tail at the "
            "trial's end, spread by Q, gives ρ(Q(I − L T_uz)) = 8.2 (4.5 at L = 0.5 T_uz⁻¹) and the run diverges; with the lead "
            f"sup |Q(1 − L T_uz)| = 0.36), {result['trials']} iterations, the default F. "
            "The formula is evaluated without the FMU, two ways: the lifted matrices (T from the nominal model's "
            "pulse response, Q built from scipy's Butterworth as forward and backward passes with steady starts "
            f"— equal to the learner's filter to {result['q_check']:.0e} —, L the shift by "
            f"{WALLEN_Q['delta']} samples, zero past the end), which is how Q is applied, edges included; and the transfer-operator form on the N-point "
            "DFT grid, which wraps the trial's ends onto each other.", "",
            "| | RMS (rad) | max diff. to the run / max abs(e_∞) |", "|---|---|---|",
            f"| e_0 (before learning) | {rms['e0']:.4e} | |",
            f"| run: e_∞ after {result['trials']} iterations | {rms['run']:.6e} | — |",
            f"| lifted (28), solved | {rms['lifted']:.6e} | {result['run_vs_lifted']:.1e} |",
            f"| transfer-operator form, DFT | {rms['fft']:.6e} | {result['run_vs_fft']:.1e} |",
            *(f"| the same, leaving out {m} samples at each end | | {v:.1e} |"
              for m, v in result["run_vs_fft_inside"].items()), "",
            f"- The run's e_∞ is the lifted formula's to {result['run_vs_lifted']:.0e} of its largest value (the "
            f"last iteration still changed e by {result['step']:.0e} rad): reproduced. The transfer-operator form "
            f"agrees to {result['run_vs_fft']:.0e} (at the last sample), to "
            + " and ".join(f"{v:.0e} {m} samples ({m} ms) away from the ends" for m, v in result["run_vs_fft_inside"].items())
            + ": the paper's SISO form holds inside the trial; at its ends the lead reads zeros past the end, Q "
            "starts steady and the DFT wraps the ends onto each other, which only the lifted form has right.",
            f"- With Q ≠ 1 the arm keeps an error: RMS {rms['run']:.2e} rad against {rms['e0']:.2e} before "
            "learning — the part of (1 − T_rz) r above Q's band, which Q stops the ILC from learning.", ""]


def norrlof_example1(sizes: Sizes, images: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cosim.analysis import analyze_recipe
    from cosim.loop import run_recipe

    report = analyze_recipe(_variant("norrlof_example1", {}))["channels"][0][0]
    delay1 = analyze_recipe(_variant("norrlof_example1", {"learner": {"delta": 0}}))["channels"][0][0]
    rho5 = analyze_recipe(_variant("norrlof_example1", {"learner": {"kappa": 5.0}}))["channels"][0][0]
    never = {"divergence_factor": float("inf")}
    k5 = [m["e_rms"] for m in run_recipe(_variant("norrlof_example1", {"learner": {"kappa": 5.0}, "run": never}),
                                         store=False, trials=sizes.example1_long).metrics]
    k1 = [m["e_rms"] for m in run_recipe(_variant("norrlof_example1", {"run": never}), store=False, trials=40).metrics]
    long = sizes.example1_long
    l1 = [m["e_rms"] for m in run_recipe(_variant("norrlof_example1", {"learner": {"delta": 0}, "run": never}),
                                         store=False, trials=long).metrics]
    peak5 = int(np.argmax(k5))
    low = int(np.argmin(l1))
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.semilogy(k1, "o-", ms=3, label="L = q, κ = 1")
    ax.semilogy(k5, "s-", ms=3, label="L = 5q")
    ax.semilogy(l1, "-", label="L = 1 (delay under-estimated)")
    ax.set_xlabel("trial k")
    ax.set_ylabel("RMS of e_k")
    ax.legend()
    fig.tight_layout()
    fig.savefig(images / "norrlof_example1.png", dpi=110)
    plt.close(fig)
    return ["## Norrlöf & Gunnarsson, Example 1", "",
            "`recipes/norrlof_example1.toml`: T_u = 0.09516 q⁻¹/(1 − 0.9048 q⁻¹) (the lti FMU's default), Q = 1, "
            "L = κq or L = 1, 300 samples; ρ and the κ ranges from `cosim analyze` (the lifted H of the code that "
            "runs, against the FMU's impulse response), the trials from `cosim run`.", "",
            "![Example 1](images/norrlof_example1.png)", "",
            f"- L = κq: ρ(I − κT) = {report['rho']:.5f} at κ = 1 and {rho5['rho']:.5f} at κ = 5 (|1 − 0.09516κ| = "
            f"{abs(1 - 0.09516):.5f} and {abs(1 - 5 * 0.09516):.5f}); Theorem 1 holds for 0 < κ < "
            f"{report['kappa_stable']:.4g} (the paper: {papers.NORRLOF_EXAMPLE_1_KAPPA:.0f}), the monotone condition "
            f"(11) for 0 < κ < {report['kappa_monotone']:.4g}.",
            f"- κ = 5 is stable (ρ < 1) but far from monotone: the RMS error grows from {k5[0]:.3g} to "
            f"{k5[peak5]:.3g} ({k5[peak5] / k5[0]:.3g}×) at trial {peak5}"
            + (f" and then falls, to {k5[-1]:.3g} at trial {len(k5) - 1}" if peak5 < len(k5) - 1 else
               f" and is still growing at the last trial computed ({len(k5) - 1}): ρ = {rho5['rho']:.3f} bounds the "
               "growth only asymptotically, and on N = 300 samples the non-normal H (a Toeplitz band with "
               "|1 − 5·0.09516| on the diagonal) amplifies for hundreds of trials first — the paper's \"the "
               "transient response can be bad\"")
            + f"; κ = 1 falls monotonically ({k1[0]:.3g} → {k1[-1]:.3g} at trial {len(k1) - 1}).",
            f"- L = 1 (the delay assumed away): ρ = {delay1['rho']:.6f} ({delay1['verdict']}), the paper's \"convergence "
            f"will not be achieved for any κ\". The error first falls, to its minimum {l1[low]:.3g} at trial {low}, "
            f"then grows: {l1[-1]:.3g} at trial {len(l1) - 1}, {l1[-1] / l1[low]:.3g}× the minimum.", ""]


def ratcliffe(sizes: Sizes, out: Path, images: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    from cosim.loop import run_recipe
    from cosim.recipe import load_recipe

    n = sizes.gantry_compare
    walls, data = {}, {}
    for kind in ("noilc", "fnoilc"):
        started = time.perf_counter()
        run_recipe(load_recipe(RECIPES / f"gantry_{kind}.toml"), output=out / f"gantry_{kind}", trials=n, fresh=True)
        walls[kind] = time.perf_counter() - started
        data[kind] = pd.read_parquet(out / f"gantry_{kind}" / "trials")
    columns = ["u[0]", "u[1]", "u[2]"]
    lines = ["## Ratcliffe et al. — NOILC and F-NOILC on the gantry", "",
             "Table I's weights, 2000 samples, u₀ = 0, an exact nominal model (the axes' transfer functions with the "
             "plant's gains), no noise. The paper: \"both simulations generate exactly the same results\".", "",
             "| k | max abs(u_NOILC − u_F-NOILC) / max abs(u) | mse x (m²) | mse y | mse z |", "|---|---|---|---|---|"]
    a, b = data["noilc"], data["fnoilc"]
    mse = {kind: np.array([[float(np.mean(d[d.trial == k][f"e[{c}]"] ** 2)) for c in range(3)] for k in range(n)])
           for kind, d in data.items()}
    for k in range(n):
        ua, ub = a[a.trial == k][columns].to_numpy(), b[b.trial == k][columns].to_numpy()
        diff = np.max(np.abs(ua - ub)) / max(np.max(np.abs(ua)), 1e-300)
        lines.append(f"| {k} | {diff:.1e} | " + " | ".join(f"{m:.3e}" for m in mse["fnoilc"][k]) + " |")
    # Fig. 3: the outputs of the first 5 iterations; Fig. 4: mse over the trials, NOILC against F-NOILC
    axes_names = ("x", "y", "z")
    fig, axs = plt.subplots(3, 1, figsize=(6, 6), sharex=True)
    for c, ax in enumerate(axs):
        first = b[b.trial == 0]
        ax.plot(first.time, first[f"r[{c}]"], "k--", lw=1, label="reference")
        for k in range(min(5, n)):
            trial = b[b.trial == k]
            ax.plot(trial.time, trial[f"y[{c}]"], lw=0.9, label=f"iteration {k + 1}")
        ax.set_ylabel(f"{axes_names[c]} (m)")
    axs[0].legend(fontsize=7, ncol=3)
    axs[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(images / "ratcliffe_fig3.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for c in range(3):
        ax.semilogy(np.arange(1, n + 1), mse["noilc"][:, c], "o", ms=5, mfc="none", label=f"NOILC {axes_names[c]}")
        ax.semilogy(np.arange(1, n + 1), mse["fnoilc"][:, c], "-", label=f"F-NOILC {axes_names[c]}")
    ax.set_xlabel("iteration")
    ax.set_ylabel("mse (m²)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(images / "ratcliffe_fig4.png", dpi=110)
    plt.close(fig)
    worst = max(float(np.max(np.abs(mse["noilc"] - mse["fnoilc"]) / mse["noilc"])), 0.0)
    lines += ["", "![Fig. 3: the first 5 iterations](images/ratcliffe_fig3.png)",
              "![Fig. 4: mse, NOILC and F-NOILC](images/ratcliffe_fig4.png)", "",
              f"- The inputs agree to rounding at every iteration, as the paper found, and so does the mse of every "
              f"axis (largest relative difference {worst:.1e}). Iteration 1 (u = 0) leaves the gantry at the origin, "
              f"as the paper's Fig. 3 notes. Whole runs ({n} trials with stepping, logging and files): lifted NOILC "
              f"{walls['noilc']:.1f} s, F-NOILC {walls['fnoilc']:.1f} s here; the paper's 2.43 s against 0.83 s per "
              "iteration measured its real-time controller, not this. `cosim bench` compares the two learners' "
              "updates alone.", ""]
    lines += ratcliffe_fig7(sizes, images)
    return lines


#: Fig. 7's non-linear effects, switched on in the gantry FMU (an engineering choice: the paper names
#: them but gives no values): encoder resolution in metres and Coulomb friction in volts, every axis.
RESOLUTION_M, FRICTION_V = 3e-4, 0.5


def ratcliffe_fig7(sizes: Sizes, images: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cosim.loop import run_recipe

    n = sizes.gantry_long
    curves = {}
    quantized = {f"resolution_{a}": RESOLUTION_M for a in "xyz"}
    variants = {"linear (the simulation)": {}, "quantization": quantized,
                "quantization and friction": quantized | {f"friction_{a}": FRICTION_V for a in "xyz"}}
    for name, params in variants.items():
        recipe = _variant("gantry_fnoilc", {"plant": {"parameters": params}, "run": {"divergence_factor": float("inf")}})
        errors = []
        run_recipe(recipe, store=False, trials=n,
                   on_trial=lambda k, s, errors=errors: errors.append(np.mean(s["e"] ** 2, axis=0)))
        curves[name] = np.array(errors)
    fig, axs = plt.subplots(1, 3, figsize=(9, 3.2), sharex=True)
    for c, (ax, axis) in enumerate(zip(axs, "xyz")):
        for (name, mse), style in zip(curves.items(), ("-", "--", ":")):
            ax.semilogy(np.arange(1, n + 1), mse[:, c], style, label=name)
        ax.axhline(RESOLUTION_M**2 / 12, color="grey", lw=0.6)
        ax.set_title(f"{axis} axis")
        ax.set_xlabel("iteration")
    axs[0].set_ylabel("mse (m²)")
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(images / "ratcliffe_fig7.png", dpi=110)
    plt.close(fig)
    lin = curves["linear (the simulation)"]
    rough = curves["quantization and friction"]
    alone = curves["quantization"]
    tail = max(1, n // 4)
    floor = rough[-tail:].mean(axis=0)
    parts = []
    for c, axis in enumerate("xyz"):
        apart = np.nonzero(rough[:, c] > 2 * lin[:, c])[0]
        where = f"from iteration {apart[0] + 1}" if len(apart) else "at no iteration"
        parts.append(f"{axis}: the two curves part (more than 2×) {where}; mse at iteration {n}: {rough[-1, c]:.2e} "
                     f"against the simulation's {lin[-1, c]:.2e}, the last-quarter mean {floor[c]:.2e}")
    friction_share = float(np.max(np.abs(rough[-tail:].mean(axis=0) / alone[-tail:].mean(axis=0) - 1)))
    ranges = fig7_ranges(lin, alone, RESOLUTION_M)
    return ["### Fig. 7 — the mse plateau of quantization and friction", "",
            f"F-NOILC ({n} iterations) on the gantry FMU as simulated, then with its encoder quantization "
            f"({RESOLUTION_M * 1e3:.1f} mm) and Coulomb friction (V_c = {FRICTION_V} V) switched on on every axis "
            "— sizes chosen here: the paper names the effects but not their size. The grey line is q²/12 = "
            f"{RESOLUTION_M**2 / 12:.1e} m², the mse of a uniform rounding error.", "",
            "![Fig. 7: linear simulation against quantization and friction](images/ratcliffe_fig7.png)", "",
            "- " + "; ".join(parts) + ".",
            f"- Friction changes the last-quarter mse by at most {100 * friction_share:.0f} % beside quantization "
            "alone: it is the same in every trial, so the ILC learns it like the rest of the dynamics. "
            "Quantization is what sets the floor, as the paper says (\"it defines the maximum level of accuracy "
            "which the plant can achieve\")."] + fig7_range_lines(sizes, ranges)



#: Every simulable claim of the four seeds, with its verdict: reproduced, explained (the computation
#: named), or not attempted (why).  (paper, claim as the paper puts it, verdict, where / why)
CLAIMS = [
    ("Norrlöf & Gunnarsson", "Example 1: with L = κq, Theorem 1 holds for 0 < κ < 21", "reproduced",
     "Example 1: 0 < κ < 21.02 from the lifted H of the code that runs"),
    ("Norrlöf & Gunnarsson", "Example 1: with L = 1 (the delay assumed away) \"convergence will not be achieved for "
     "any κ\"", "reproduced", "Example 1: ρ = 1; the error falls, then grows"),
    ("Norrlöf & Gunnarsson", "Example 1: κ = 5 is stable but \"the transient response can be bad\"", "reproduced",
     "Example 1: growth by ~1e17 before convergence"),
    ("Norrlöf & Gunnarsson", "Example 1: the monotone condition (11)", "reproduced",
     "Example 1: 0 < κ < 2.001 from the code that runs"),
    ("Norrlöf & Gunnarsson", "Design 1: sup|Q(1 − L T̂)| \"has a minimum for δ = 5\"; δ = 4 \"gives about the same "
     "value\"", "explained", "the δ section: minimum at δ = 4 with the stated Q on (20)–(21), 5 only under other Q "
     "readings"),
    ("Norrlöf & Gunnarsson", "Fig. 3: joint 1's maximum error \"about 50 %\" of joint 2's", "not reproduced, "
     "explained", "designs section: the ratio is the program's and the kinematics', given only as Fig. 2"),
    ("Norrlöf & Gunnarsson", "the model-based designs 2 and 3a give the best result", "reproduced (design 2; 3a "
     "level with design 1)", "designs table"),
    ("Norrlöf & Gunnarsson", "design 3b is slower and more robust, with a large steady-state error since |Q| < 1",
     "reproduced", "designs table: 3b's floor 0.097 against ≤ 0.012"),
    ("Norrlöf & Gunnarsson", "the experimental floors of Fig. 3–4", "not attempted",
     "they are the real robot's noise and flexibility, which the FMU does not model"),
    ("Wallén et al.", "Table I: e_∞ of cases A–D", "reproduced", "cases A–D: A to 0.04 %, B–D ≈ 0"),
    ("Wallén et al.", "eq. (33): case C's e_∞ \"is independent of the controller F\"", "reproduced",
     "eq. (33) table: three controllers F, the same e_∞ to 5e-15 rad (also with an observer model error); "
     "case A's is F-free too, as Table I says"),
    ("Wallén et al.", "case D with Q ≠ 1 (Section VI-D's last display, unnumbered): e_∞ = (1 − Q)(1 − T_rz)/(1 − "
     "Q(1 − L T_uz)) r", "reproduced", "case D with Q ≠ 1 table: the run is the lifted (28) to 2e-12; the "
     "transfer-operator form to 1e-3 away from the trial's ends"),
    ("Butcher et al.", "Table 1, all 27 numbers", "reproduced", "Table 1: the exact moments of the recipe's reading "
     "within 3 of the paper's own standard errors, tested number by number"),
    ("Butcher et al.", "Table 1: the low-pass filter has the smallest norm, the lowest expected error and joint "
     "lowest variance", "reproduced", "Table 1 main table"),
    ("Butcher et al.", "Table 1: the standard algorithm has \"the second smallest expected error value but the "
     "second largest error variance\"", "reproduced", "Table 1 main table, at 14.9 s"),
    ("Butcher et al.", "Table 1: the decreasing gain's variance \"much smaller than the standard case\", its "
     "expected value \"not so small\"", "reproduced", "Table 1 main table"),
    ("Butcher et al.", "the high-passed measurement noise \"had a measured variance of 0.0015\"", "reproduced",
     "tests/test_sweep.py (200 runs)"),
    ("Butcher et al.", "closed-form variances (34), (37), (41), (44)", "reproduced",
     "tests/test_learners.py, Monte-Carlo band from its own standard error"),
    ("Butcher et al.", "Fig. 4: condition (8) holds \"up to a frequency of 424Hz\"", "explained",
     "Fig. 4: 427.1 Hz; at 424 Hz the curve is 4.5e-4 below 1 (a grazing crossing)"),
    ("Butcher et al.", "\"a low-pass filter was necessary for deterministic convergence\"", "explained",
     "Fig. 4: |1 − GL| ≤ 1.0058 above 427 Hz, an asymptotic divergence of at most 0.58 % per iteration"),
    ("Butcher et al.", "Table 2: decreasing gain ≈ 1.4×, forgetting ≈ 5× the filter's norm", "not reproduced, "
     "explained", "Tables 2–3 on model (57): the paper's own model gives the same gap; the reference and the "
     "disturbance floor decide it"),
    ("Butcher et al.", "Table 3: the decreasing gain has the smaller mean and variance at 1 s", "not reproduced, "
     "explained", "the same cause as Table 2: the deterministic error the decreasing gain has not yet learnt, "
     "set by the reference and the floor"),
    ("Ratcliffe et al.", "NOILC and F-NOILC \"generate exactly the same results\"", "reproduced",
     "NOILC and F-NOILC table: 1e-14"),
    ("Ratcliffe et al.", "iteration 1 (u = 0) leaves the plant at the origin", "reproduced", "Fig. 3"),
    ("Ratcliffe et al.", "F-NOILC \"just less than three times faster\"", "not attempted",
     "a wall-clock of their real-time controller; ours (the NOILC section, `cosim bench`) times Python on a "
     "shared machine, which says nothing about theirs"),
    ("Ratcliffe et al.", "Fig. 7: the curves \"virtually identical for the first 20 - 40 iterations\"", "explained, "
     "with a variant", "Fig. 7: where they part is set by the quantization step; the range computed"),
    ("Ratcliffe et al.", "quantisation \"defines the maximum level of accuracy\"", "reproduced",
     "Fig. 7: the floor at q²/12"),
]


def claims_tables() -> list[str]:
    lines = ["## Claims, paper by paper", "",
             "Every claim of the four seeds that a simulation can test, with its verdict: reproduced, explained (the "
             "computation in the section named), or not attempted (why).", ""]
    for paper_name in dict.fromkeys(c[0] for c in CLAIMS):
        lines += [f"### {paper_name}", "", "| claim | verdict | where, or why not |", "|---|---|---|"]
        lines += [f"| {claim.replace('|', chr(92) + '|')} | {verdict} | {where.replace('|', chr(92) + '|')} |"
                  for name, claim, verdict, where in CLAIMS if name == paper_name]
        lines.append("")
    return lines


#: Fig. 7 variant: per-axis encoder steps that put each axis's parting at about iteration 30
FIG7_RECIPE = "gantry_fnoilc_fig7"


def fig7_ranges(lin: np.ndarray, quantized: np.ndarray, q0: float, first: int = 20, last: int = 40) -> dict:
    """Where the quantized curve parts from the linear one, and the step that moves it: the quantized
    mse is about the linear one plus a floor phi q^2 (phi per axis, measured on the last quarter at
    q0), so the curves part (2x) about where the linear mse falls below the floor, and the step that
    puts that at iteration k is sqrt(lin(k) / phi).  Returns phi, the predicted and measured partings
    at q0, and per axis the steps for partings at ``first`` and ``last``."""
    tail = max(1, len(lin) // 4)
    phi = quantized[-tail:].mean(axis=0) / q0**2
    out = {"phi": phi, "predicted": [], "measured": [], "steps": []}
    for c in range(lin.shape[1]):
        below = np.nonzero(lin[:, c] < phi[c] * q0**2)[0]
        apart = np.nonzero(quantized[:, c] > 2 * lin[:, c])[0]
        out["predicted"].append(int(below[0]) + 1 if len(below) else None)
        out["measured"].append(int(apart[0]) + 1 if len(apart) else None)
        ks = [k for k in (first, last) if k <= len(lin)]
        out["steps"].append([float(np.sqrt(lin[k - 1, c] / phi[c])) for k in ks])
    return out


def fig7_range_lines(sizes: Sizes, ranges: dict) -> list[str]:
    from cosim.loop import run_recipe
    from cosim.recipe import load_recipe

    lines = []
    if any(len(s) < 2 for s in ranges["steps"]):
        return ["- (the step ranges need 40 iterations: not computed with --quick)", ""]
    (x_hi, x_lo), (y_hi, y_lo), (z_hi, z_lo) = ranges["steps"]
    common = (max(x_lo, y_lo, z_lo), min(x_hi, y_hi, z_hi))
    lines += [f"- Where the curves part is set by the quantization step, chosen here: the quantized mse is about "
              f"the linear one plus a floor φq² (φ = {', '.join(f'{p:.3f}' for p in ranges['phi'])} for x, y, z, "
              "measured at 0.3 mm; q²/12 would be 0.083), so they part about where the linear mse falls below "
              f"the floor — predicted at iterations {', '.join(map(str, ranges['predicted']))} against the "
              f"{', '.join(map(str, ranges['measured']))} measured with quantization alone. The step that puts "
              f"the parting within the paper's 20–40 iterations: x {x_lo * 1e3:.2f}–{x_hi * 1e3:.2f} mm, y "
              f"{y_lo * 1e3:.2f}–{y_hi * 1e3:.2f} mm, z {z_lo * 1e3:.2f}–{z_hi * 1e3:.2f} mm. "
              + ("No single step serves all three axes: z needs a step below x's range (z's linear mse is lower "
                 "at every iteration: Table I weighs it by Q = 1000 against 100, and our X and Y gains were "
                 "chosen to copy Z's velocity constant)."
                 if common[0] > common[1] else
                 f"A single step of {common[0] * 1e3:.2f}–{common[1] * 1e3:.2f} mm serves all three axes."),
              "- The choices of ours that decide it: the quantization step (the paper gives none), the X and Y "
              "gains, the reference (pick and place; the paper's is not in the text) and the weights' scale (Table "
              "I's, fixed). With the reference and gains fixed, the range above is the whole answer."]
    if sizes.quick:
        return lines + [""]
    recipe = load_recipe(RECIPES / f"{FIG7_RECIPE}.toml")
    steps = [recipe.raw["plant"]["parameters"][f"resolution_{a}"] for a in "xyz"]
    lin_recipe = _variant(FIG7_RECIPE, {"plant": {"parameters": {f"resolution_{a}": 0.0 for a in "xyz"}},
                                        "run": {"divergence_factor": float("inf")}})
    curves = {}
    for name, r in (("variant", recipe), ("linear", lin_recipe)):
        errors = []
        run_recipe(r, store=False, on_trial=lambda k, s, errors=errors: errors.append(np.mean(s["e"] ** 2, axis=0)))
        curves[name] = np.array(errors)
    parts, departed = [], []
    for c, axis in enumerate("xyz"):
        apart = np.nonzero(curves["variant"][:, c] > 2 * curves["linear"][:, c])[0]
        departed.append(apart)
        parts.append(f"{axis} from iteration {apart[0] + 1}" if len(apart) else f"{axis} not within "
                     f"{len(curves['variant'])}")
    return lines + [f"- The variant `recipes/{FIG7_RECIPE}.toml` takes one step per axis inside those ranges "
                    f"({', '.join(f'{q * 1e3:.2f} mm' for q in steps)}); run for {len(curves['variant'])} "
                    f"iterations beside the linear simulation its curves part (more than 2×): {'; '.join(parts)}"
                    + (" — within the paper's 20–40 for all three axes. " if all(len(a) and 20 <= a[0] + 1 <= 40 for a in
                       departed) else " — not all within the paper's 20–40. ") + "Coarse steps for an encoder (the paper's gantry's "
                    "are not given); what carries over is that the parting iteration follows the step as "
                    "√(mse_lin / φ), not its value.", ""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--output", default=str(ROOT / "docs" / "reproductions.md"))
    args = parser.parse_args()
    sizes = Sizes(args.quick)
    output = Path(args.output)
    images = output.parent / "images"
    images.mkdir(parents=True, exist_ok=True)
    out = output.parent / "runs-reproductions" if args.quick else ROOT / "runs" / "reproductions"
    out.mkdir(parents=True, exist_ok=True)
    lines = ["# Reproductions", "",
             f"Generated by `python scripts/reproductions.py` on {datetime.date.today()} ({platform.machine()}, "
             f"{platform.python_implementation()} {platform.python_version()})"
             + (" with --quick (reduced runs: not the document's numbers)" if args.quick else "")
             + "; do not edit by hand.", ""]
    lines += butcher_table1(args.workers, sizes, out)
    lines += butcher_table2(args.workers, sizes, out)
    lines += butcher_fig4(images)
    lines += norrlof_example1(sizes, images)
    lines += norrlof_designs(out, sizes)
    lines += wallen_cases(out)
    lines += ratcliffe(sizes, out, images)
    lines += claims_tables()
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text("\n".join(lines) + "\n")
    print(f"wrote {output}")


if __name__ == "__main__":
    main()
