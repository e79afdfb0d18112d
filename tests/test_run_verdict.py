"""Every run states its verdict (cosim.verdict): in summary.json with the numbers that decided it, in
its last line, in its recording, and in its exit code (5: every trial ran, learning not converging)."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import cosim
from cosim.verdict import REGROWTH, TREND_WINDOW, judge

from hostile import cli

LTI = """
[run]
trials = {trials}
tolerance = {tolerance}
[plant]
fmu = "lti"
ilc_enters = "input"
[reference]
samples = 300
kind = "point_to_point"
positions = [0.0, 1.0, 0.0]
start = 2.0
move_time = 10.0
dwell = 6.0
[learner]
kind = "heuristic"
kappa = {kappa}
delta = 1
[log]
rerun = {rerun}
plot = false
{disturbance}
"""


def lti_recipe(tmp_path: Path, name: str, kappa: float, trials: int = 8, tolerance: float = 0.0,
               rerun: bool = False, disturbance: str = "") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(LTI.format(trials=trials, kappa=kappa, tolerance=tolerance, rerun=str(rerun).lower(),
                               disturbance=disturbance))
    return path


def basis_from_trial_files(run_dir: Path) -> dict:
    """The verdict's numbers computed here from the trial Parquet files alone: e_rms over all samples
    and channels, per trial; the least-squares slope of log10 e_rms over the last TREND_WINDOW."""
    trials = pd.read_parquet(run_dir / "trials")
    columns = [c for c in trials.columns if c.startswith("e[")]
    rms = [float(np.sqrt(np.mean(group[columns].to_numpy() ** 2))) for _, group in trials.groupby("trial")]
    window = rms[-TREND_WINDOW:]
    slope = np.polyfit(np.arange(len(window)), np.log10(window), 1)[0]
    return {"iterations": len(rms), "first_rms": rms[0], "best_rms": min(rms), "best_iteration": int(np.argmin(rms)),
            "last_rms": rms[-1], "trend_window": len(window), "trend_from": len(rms) - len(window),
            "trend_slope": slope}


def assert_basis(summary: dict, expected: dict) -> None:
    basis = summary["verdict_basis"]
    for key in ("iterations", "best_iteration", "trend_window", "trend_from"):
        assert basis[key] == expected[key], key
    for key in ("first_rms", "best_rms", "last_rms"):      # the loop's RMS is scaled by the peak: rounding apart
        assert basis[key] == pytest.approx(expected[key], rel=1e-13, abs=0), key
    assert basis["trend_slope"] == pytest.approx(expected["trend_slope"], rel=1e-10, abs=1e-14)


def test_an_anti_learning_run_is_not_converging_exit_5_one_line_and_it_survives_resume(tmp_path):
    """kappa < 0 learns the wrong way: the error grows every trial, slower than divergence_factor."""
    from rerun.chunk import RrdReader

    recipe = lti_recipe(tmp_path, "anti", kappa=-0.2, rerun=True)
    run_dir = tmp_path / "anti"
    first = cli(["run", recipe, "--output", run_dir, "--trials", "4", "-q", "--no-rerun"])   # recorded on resume
    assert first.code == 5, first.err
    resumed = cli(["run", "--resume", run_dir, "--trials", "8", "-q"])
    assert resumed.code == 5 and resumed.out == "", resumed.err
    assert len(resumed.err_lines) == 1, resumed.err
    line = resumed.err_lines[0]
    summary = json.loads((run_dir / "summary.json").read_text())
    expected = basis_from_trial_files(run_dir)
    assert summary["status"] == "completed" and summary["verdict"] == "not converging"
    assert expected["iterations"] == 8 and expected["last_rms"] > 3 * expected["first_rms"]
    assert_basis(summary, expected)
    said = (f"not converging: learning RMS rose from {expected['first_rms']:.3e} to {expected['last_rms']:.3e} in "
            "8 iterations (see cosim analyze)")
    assert summary["verdict_message"] == said
    assert line.startswith(f"cosim: anti: completed: 8 trials completed; {said}; controlled RMS "), line
    assert line.endswith(f"results in {run_dir}")
    # the recording of the resumed run ends with the verdict, in its text document
    documents = [c.to_record_batch().column("TextDocument:text").to_pylist()[-1][0]
                 for c in RrdReader(run_dir / "run.rrd").stream().to_chunks() if c.entity_path == "/verdict"]
    assert len(documents) == 1 and documents[0].startswith(f"### not converging\n\n{said}\n"), documents
    assert f"| last_rms | {summary['verdict_basis']['last_rms']:.6g} |" in documents[0]
    # the API says it too
    run = cosim.Run(run_dir)
    assert run.verdict == "not converging"


def test_a_learning_run_is_converging_exit_0_and_a_tolerance_run_converged(tmp_path):
    recipe = lti_recipe(tmp_path, "learns", kappa=1.0)
    good = cosim.run(recipe, output=tmp_path / "learns")
    assert (good.status, good.verdict, good.exit_code) == ("completed", "converging", 0)
    summary = good.summary
    assert_basis(summary, basis_from_trial_files(good.output))
    assert summary["verdict_basis"]["trend_slope"] < 0
    assert summary["verdict_message"].startswith(
        f"converging: learning RMS fell from {summary['verdict_basis']['first_rms']:.3e} to ")
    # the same design with a tolerance it reaches in the 8 trials: the run stops there, converged
    tolerance = 1.5 * summary["metrics"][5]["z_rms"]
    done = cli(["run", lti_recipe(tmp_path, "tolerant", kappa=1.0, tolerance=tolerance), "--output",
                tmp_path / "tolerant", "-q"])
    assert done.code == 0, done.err
    summary = json.loads((tmp_path / "tolerant" / "summary.json").read_text())
    assert (summary["status"], summary["verdict"], summary["trials_done"]) == ("converged", "converged", 6)
    assert f"converged: controlled RMS {summary['metrics'][5]['z_rms']:.3e} reached the tolerance" in done.out
    # with measurement noise (std 0.01) the error settles at its noise floor and wanders there, up as
    # well as down: converging, not "not converging"
    noisy = cosim.run(lti_recipe(tmp_path, "noisy", kappa=1.0, trials=15,
                                 disturbance="[disturbance]\nmeasurement = { variance = 1e-4 }"),
                      output=tmp_path / "noisy")
    e = [m["e_rms"] for m in noisy.summary["metrics"]]
    assert e[-1] > 1.05 * min(e) and 0.005 < e[-1] < 0.02, e          # at the floor, above its best
    assert (noisy.verdict, noisy.exit_code) == ("converging", 0)
    assert "settled near its floor" in noisy.summary["verdict_message"]
    assert_basis(noisy.summary, basis_from_trial_files(noisy.output))
    # one trial: nothing to compare yet
    short = cosim.run(recipe, trials=1, output=tmp_path / "short")
    assert (short.verdict, short.exit_code) == ("too short", 0)


def rows(values):
    return [{"trial": k, "e_rms": v, "z_rms": v} for k, v in enumerate(values)]


@pytest.mark.parametrize("values, verdict", [
    ([1.0, 0.5, 0.25, 0.125], "converging"),                                 # still falling
    # settled at its noise floor, up and down by 20 %: converging, not "not converging"
    ([1.0, 0.1, 0.011, 0.0095, 0.0112, 0.0098, 0.0118, 0.0101, 0.0114], "converging"),
    ([1.0, 1.0, 1.0], "not converging"),                                     # learns nothing
    ([0.0, 0.0], "converging"),                     # tracked exactly from the start: nothing left to learn
    ([2.173e-2, 2.6e-2, 3.1e-2, 3.7e-2, 4.4e-2, 5.2e-2, 5.9e-2, 6.571e-2], "not converging"),   # the run
    # fell, then grew back past REGROWTH times its best and still rising
    ([1.0, 0.1, 0.01, 0.013, 0.017, 0.022, 0.029], "not converging"),
])
def test_the_rules_of_the_verdict_table(values, verdict):
    assert judge(rows(values), "completed").verdict == verdict
    assert REGROWTH == 2.0


def test_a_manual_run_that_does_not_learn_exits_5_at_its_last_step(tmp_path, capsys):
    from cosim.cli import main

    recipe = lti_recipe(tmp_path, "anti_manual", kappa=-0.2)
    session = cosim.Session(recipe, tmp_path / "manual", trials=3, rerun=False)
    with cosim.open_plant("lti") as plant:
        for _ in range(2):
            out = session.record(plant.run_trial(session.next_input()).outputs)
            assert out["status"] == "waiting" and out["verdict"] in ("too short", "not converging")
        trial = plant.run_trial(session.next_input())
        measured = tmp_path / "m2.parquet"
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table({"trial": [2] * len(trial.time), "time": trial.time, **trial.outputs}), measured)
    assert main(["step", str(tmp_path / "manual"), "--measured", str(measured)]) == 5
    assert "not converging: learning RMS rose from" in capsys.readouterr().out
    assert cosim.Run(tmp_path / "manual").verdict == "not converging"
