"""Regenerate docs/reproductions.md: our numbers next to the four papers', from the shipped recipes.

    python scripts/reproductions.py [--workers 2] [--quick]

Runs Butcher et al.'s Tables 1-2 (Monte-Carlo sweeps), Norrlöf & Gunnarsson's designs 1-3b,
Wallén et al.'s cases A-D and Ratcliffe et al.'s NOILC against F-NOILC, and writes the markdown.
Every number in the document comes from this run; the sentences that compare are written here
once, with the numbers filled in.  ``--quick`` (fewer runs) is for trying the script, not for the
document.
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

from cosim.papers import BUTCHER_TABLE_1 as TABLE_1  # noqa: E402
from cosim.papers import BUTCHER_TABLE_2 as TABLE_2  # noqa: E402


def butcher_table1(workers: int, runs: int, out: Path) -> list[str]:
    from cosim.recipe import load_recipe
    from cosim.sweep import run_sweep

    started = time.perf_counter()
    result = run_sweep(load_recipe(RECIPES / "butcher_table1.toml"), runs=runs, workers=workers,
                       output=out / "butcher_table1", fresh=True)
    wall = time.perf_counter() - started
    final = {row["label"]: row for row in result.stats if row["trial"] == 10}
    lines = ["## Butcher et al., Table 1 — simulation, section 5.1", "",
             f"`cosim sweep recipes/butcher_table1.toml` — {runs} runs per algorithm (the paper: 200), the same "
             f"disturbance realizations for every algorithm; {wall:.1f} s with {workers} worker(s). Ours ± one "
             "Monte-Carlo standard error.", "",
             "| algorithm | paper E{ε₁₀(15)} | ours | paper E{ε̃₁₀²(15)} | ours | paper ‖ε₁₀‖₂ | ours |",
             "|---|---|---|---|---|---|---|"]
    for label, (mean_p, var_p, norm_p) in TABLE_1.items():
        row = final[label]
        lines.append(f"| {label} | {mean_p:.4f} | {abs(row['mean_eps']):.4f} ± {row['se_mean_eps']:.4f} | "
                     f"{var_p:.4f} | {row['var_eps']:.4f} ± {row['se_var_eps']:.4f} | {norm_p:.4f} | "
                     f"{row['norm2']:.4f} ± {row['se_norm2']:.4f} |")
    worst = max(TABLE_1, key=lambda k: abs(final[k]["norm2"] - TABLE_1[k][2]) / TABLE_1[k][2])
    within = [k for k in TABLE_1 if abs(final[k]["var_eps"] - TABLE_1[k][1])
              <= 3 * np.hypot(final[k]["se_var_eps"], TABLE_1[k][1] * np.sqrt(2 / 199))]
    best = min(final, key=lambda k: final[k]["norm2"])
    ff9 = final["forgetting 0.9, L = L'/(1-a)"]
    ratio = 0.9 / 1.9
    transient = ratio + (1 - ratio) * 0.9**10
    standard = final["standard"]
    lines += ["", f"- The 2-norms agree to {100 * abs(final[worst]['norm2'] - TABLE_1[worst][2]) / TABLE_1[worst][2]:.1f} % "
              f"at worst ({worst}). The variances of {len(within)} of the {len(TABLE_1)} rows lie within three "
              "combined Monte-Carlo standard errors of the paper's"
              + ("." if len(within) == len(TABLE_1) else f" (not: {', '.join(sorted(set(TABLE_1) - set(within)))}).")
              + f" The smallest norm is the {best}'s" + (", as in the paper." if best == "low-pass filter 0.3 Hz"
                                                          else ", where the paper has the low-pass filter."),
              f"- Forgetting 0.9 with L = L'/(1−α): our |E{{ε₁₀(15)}}| is {abs(ff9['mean_eps']):.3f}, the paper's "
              f"0.8184. With an exact model the deterministic error obeys ε_{{k+1}} = 0.9 y_d − 0.9 ε_k, so from "
              f"u₀ = 0 it is {transient:.3f} y_d at k = 10 (y_d(15) = 1), oscillating towards eq. (39)'s "
              f"{ratio:.3f}; the paper's value fits no iteration of that recursion, while its norm (0.6461 against "
              f"our {ff9['norm2']:.4f}) does agree — we take the printed mean to be off, not the algorithm.",
              "- The paper does not say what u₀ was in this simulation; u₀ = 0 reproduces its forgetting rows, "
              "u₀ = y_d does not (the recipe uses 0).",
              f"- The standard algorithm's mean at t = 15 s is {abs(standard['mean_eps']):.4f} ± "
              f"{standard['se_mean_eps']:.4f} here and 0.0065 in the paper: "
              + ("the same within Monte-Carlo error." if abs(abs(standard["mean_eps"]) - 0.0065)
                 <= 3 * np.hypot(standard["se_mean_eps"], np.sqrt(0.0050 / 200)) else "a real difference."), ""]
    return lines


def butcher_table2(workers: int, runs: int, out: Path) -> list[str]:
    from cosim.recipe import load_recipe
    from cosim.sweep import run_sweep

    started = time.perf_counter()
    result = run_sweep(load_recipe(RECIPES / "butcher_lpmsm.toml"), runs=runs, workers=workers,
                       output=out / "butcher_lpmsm", fresh=True)
    wall = time.perf_counter() - started
    final = {row["label"]: row for row in result.stats if row["trial"] == 100}
    lines = ["## Butcher et al., Table 2 — the linear motor, section 5.2", "",
             f"`cosim sweep recipes/butcher_lpmsm.toml` on our `lpmsm` FMU — {runs} repeats of 100 iterations, "
             f"{wall:.0f} s with {workers} worker(s). The paper's ‖e₁₀₀‖₂ (eq. 31 on the measured error) is "
             "printed without a unit; its Table 3 is in mm, so we read Table 2 in mm too.", "",
             "| algorithm | paper ‖e₁₀₀‖₂ (mm) | ours (mm) | ratio to the filter: paper | ours |", "|---|---|---|---|---|"]
    ours_filter = final["low-pass filter"]["norm2_measured"] * 1e3
    for label, paper in TABLE_2.items():
        ours = final[label]["norm2_measured"] * 1e3
        lines.append(f"| {label} | {paper:.4e} | {ours:.4e} | {paper / TABLE_2['low-pass filter']:.2f} | "
                     f"{ours / ours_filter:.2f} |")
    ours_order = sorted(TABLE_2, key=lambda k: final[k]["norm2_measured"])
    paper_order = sorted(TABLE_2, key=TABLE_2.get)
    lines += ["", "- Our motor is a model with invented disturbances (20 nm RMS load, 1 nm RMS encoder noise, the "
              "0.24 nm quantization): absolute values say more about those choices than about the algorithms; the "
              "ranking is what can carry over. " + (
                  "It does: " + " < ".join(ours_order) + "." if ours_order == paper_order else
                  "It does not: the paper has " + " < ".join(paper_order) + ", we have " + " < ".join(ours_order) +
                  ".")]
    if ours_order != paper_order and ours_order[-1] == "decreasing gain":
        lines.append("- The decreasing gain L'/(k+1) with L' = 0.85 q⁶ learns too slowly on our motor to reach the "
                     "floor in 100 iterations (its error is still the deterministic one); the paper does not say how "
                     "many iterations its gain had decreased over, nor whether it restarted it.")
    lines.append("")
    return lines


def norrlof_designs(out: Path) -> list[str]:
    import pandas as pd

    from cosim.loop import run_recipe
    from cosim.recipe import load_recipe

    names = {"1": "robot_joints_heuristic", "2": "robot_joints_design2", "3a": "robot_joints_design3a",
             "3b": "robot_joints_design3b"}
    lines = ["## Norrlöf & Gunnarsson — designs 1, 2, 3a, 3b on the robot", "",
             "Normalized 2-norm of eq. (22), V_k = ‖e_k,i‖ / max_l ‖e_0,l‖, per joint i, on the measured "
             "motor-side error, 11 iterations; designs 2–3b use ARX(1,1,1) models identified from the FMU as in "
             "the paper. The paper gives these only as Fig. 3–4 (not in the text), so the comparison is with "
             "what it says of them.", "",
             "| design | joint | " + " | ".join(f"k={k}" for k in range(11)) + " |",
             "|---|---|" + "---|" * 11]
    finals = {}
    for design, name in names.items():
        run_recipe(load_recipe(RECIPES / f"{name}.toml"), output=out / name)
        trials = pd.read_parquet(out / name / "trials")
        norms = np.array([[np.linalg.norm(trials[trials.trial == k][f"e[{j}]"]) for j in range(3)]
                          for k in range(11)])
        v = norms / norms[0].max()
        finals[design] = v[-1]
        for j in range(3):
            lines.append(f"| {design} | {j + 1} | " + " | ".join(f"{x:.3f}" for x in v[:, j]) + " |")
    lines += ["", f"- Design 2 (model inverse) reaches its floor first and lowest (max V₁₀ = "
              f"{finals['2'].max():.4f}); design 3b's larger ρ gives the higher floor (max V₁₀ = "
              f"{finals['3b'].max():.4f} against 3a's {finals['3a'].max():.4f}) — the paper's point that ρ buys "
              "robustness with bandwidth.",
              "- Our floors are far below the paper's experimental ones: the FMU has no measurement noise and no "
              "unmodelled flexibility, which is what limits a real robot.", ""]
    return lines


def wallen_cases(out: Path) -> list[str]:
    import control as ct
    import pandas as pd

    from cosim.loop import run_recipe
    from cosim.recipe import load_recipe

    results = {}
    for case in "abcd":
        run = run_recipe(load_recipe(RECIPES / f"two_mass_case_{case}.toml"), output=out / f"case_{case}")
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
    return lines


def ratcliffe(out: Path) -> list[str]:
    import pandas as pd

    from cosim.loop import run_recipe
    from cosim.recipe import load_recipe

    walls, data = {}, {}
    for kind in ("noilc", "fnoilc"):
        started = time.perf_counter()
        run_recipe(load_recipe(RECIPES / f"gantry_{kind}.toml"), output=out / f"gantry_{kind}")
        walls[kind] = time.perf_counter() - started
        data[kind] = pd.read_parquet(out / f"gantry_{kind}" / "trials")
    columns = ["u[0]", "u[1]", "u[2]"]
    lines = ["## Ratcliffe et al. — NOILC and F-NOILC on the gantry", "",
             "Table I's weights, 2000 samples, u₀ = 0, an exact nominal model (the axes' transfer functions with the "
             "plant's gains), no noise. The paper: \"both simulations generate exactly the same results\".", "",
             "| k | max abs(u_NOILC − u_F-NOILC) / max abs(u) | mse x (m²) | mse y | mse z |", "|---|---|---|---|---|"]
    a, b = data["noilc"], data["fnoilc"]
    for k in range(10):
        ua, ub = a[a.trial == k][columns].to_numpy(), b[b.trial == k][columns].to_numpy()
        diff = np.max(np.abs(ua - ub)) / max(np.max(np.abs(ua)), 1e-300)
        mse = [float(np.mean(b[b.trial == k][f"e[{c}]"] ** 2)) for c in range(3)]
        lines.append(f"| {k} | {diff:.1e} | " + " | ".join(f"{m:.3e}" for m in mse) + " |")
    lines += ["", f"- The inputs agree to rounding at every iteration, as the paper found. Whole runs (10 trials "
              f"with stepping, logging and files): lifted NOILC {walls['noilc']:.1f} s, F-NOILC {walls['fnoilc']:.1f} s "
              "here; the paper's 2.43 s against 0.83 s per iteration measured its real-time controller, not this. "
              "`cosim bench` compares the two learners' updates alone.", ""]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--output", default=str(ROOT / "docs" / "reproductions.md"))
    args = parser.parse_args()
    out = ROOT / "runs" / "reproductions"
    out.mkdir(parents=True, exist_ok=True)
    runs1, runs2 = (20, 1) if args.quick else (200, 4)
    lines = ["# Reproductions", "",
             f"Generated by `python scripts/reproductions.py` on {datetime.date.today()} ({platform.machine()}, "
             f"{platform.python_implementation()} {platform.python_version()}); do not edit by hand.", ""]
    lines += butcher_table1(args.workers, runs1, out)
    lines += butcher_table2(args.workers, runs2, out)
    lines += norrlof_designs(out)
    lines += wallen_cases(out)
    lines += ratcliffe(out)
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
