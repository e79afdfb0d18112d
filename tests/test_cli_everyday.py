"""The everyday command line (issue #28, item 5): --version, one-line argparse errors, cosim view
without a display and --web, the start phases' status lines, a sweep's reuse and n/a, completion."""

import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from importlib.metadata import version
from pathlib import Path

import pytest

from cosim import status
from cosim.cli import build_parser
from hostile import SMALL_RECIPE, assert_ok, assert_refused, cli, write_recipe

QUIET_LOG = "\n[log]\nrerun = false\nplot = false\n"


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A real .rrd, written by the rerun SDK in a process of its own."""
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    subprocess.run([sys.executable, "-c", "import rerun as rr, sys\nrr.init('cosim-test')\nrr.save(sys.argv[1])\n"
                    "rr.log('e', rr.Scalars([1.0]))\n", str(path)], check=True, timeout=120)
    assert path.stat().st_size > 0
    return path


def test_version_prints_the_package_version():
    outcome = cli(["--version"])
    assert outcome.code == 0 and outcome.out == f"cosim {version('cosim')}\n" and outcome.err == ""


@pytest.mark.parametrize("argv, line", [
    ([], "cosim: error: the following arguments are required: command (see cosim --help)"),
    (["run", "--trials", "x"], "cosim: error: run: argument --trials: invalid int value: 'x' (see cosim run --help)"),
    (["fmus", "build", "--fmi", "5"],
     "cosim: error: fmus build: argument --fmi: invalid choice: 5 (choose from 2, 3) (see cosim fmus build --help)"),
    (["completion", "fish"], "cosim: error: completion: argument shell: invalid choice: 'fish' (choose from 'bash', "
                             "'zsh', 'tcsh') (see cosim completion --help)"),
], ids=["no-command", "run-bad-int", "fmus-build-choice", "completion-shell"])
def test_an_argument_error_is_one_line_with_one_prefix(argv, line):
    outcome = cli(argv)
    assert outcome.code == 2 and outcome.err == line + "\n", outcome.err


def test_every_subcommand_refuses_an_unknown_option_in_one_line():
    commands = [name for action in build_parser()._actions if hasattr(action, "choices") and action.choices
                for name in action.choices if name != "--version"]
    assert {"run", "sweep", "view", "completion", "fmus"} <= set(commands)
    for command in commands:
        line = assert_refused(cli([command, "--no-such-option"]), 2)
        assert line.startswith("cosim: error: ") and "cosim: error: cosim" not in line, line


def test_view_without_a_display_is_one_line_offering_web(recording, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    line = assert_refused(cli(["view", recording]), 2)
    assert line == (f"cosim: error: cosim view: no display here (neither DISPLAY nor WAYLAND_DISPLAY is set) for "
                    f"rerun's viewer; serve it to a browser instead: cosim view --web {recording}")


@pytest.mark.slow
def test_view_whose_window_cannot_open_is_one_line_offering_web(recording, tmp_path):
    """A DISPLAY that names no X server: rerun's own viewer starts and fails in winit."""
    result = subprocess.run([sys.executable, "-m", "cosim", "view", str(recording)], capture_output=True, text=True,
                            timeout=120, env={**os.environ, "DISPLAY": ":97", "WAYLAND_DISPLAY": ""})
    assert result.returncode == 2, result.stderr
    assert result.stderr == (f"cosim: error: cosim view: rerun's viewer cannot open a window here (winit: "
                             f"EventLoopError); serve it to a browser instead: cosim view --web {recording}\n")


def _free_ports(count: int) -> list[int]:
    sockets = [socket.socket() for _ in range(count)]
    try:
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


def test_view_web_serves_the_viewer_page_and_stops_on_sigterm(recording):
    web, grpc = _free_ports(2)
    server = subprocess.Popen([sys.executable, "-m", "cosim", "view", "--web", str(recording), "--port", str(web),
                               "--grpc-port", str(grpc)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = server.stdout.readline()            # printed once the page answers
        assert line == (f"serving {recording} at http://localhost:{web}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A"
                        f"{grpc}%2Fproxy\n"), line
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
            body = page.read().decode()
            assert page.status == 200 and page.headers.get_content_type() == "text/html"
        assert body.lstrip().lower().startswith("<!doctype html>") and "Rerun" in body
        with socket.create_connection(("127.0.0.1", grpc), timeout=5):   # the recording's own port answers
            pass
        started = time.monotonic()
        server.send_signal(signal.SIGTERM)
        _, err = server.communicate(timeout=20)
        assert time.monotonic() - started < 5
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    assert server.returncode == 143, err
    assert err.splitlines()[-1] == "cosim: terminated", err
    assert re.search(rf"ssh -L {web}:localhost:{web} -L {grpc}:localhost:{grpc}", err), err
    for port in (web, grpc):                      # rerun's server went with it
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port), timeout=2).close()


def test_start_phases_are_announced_unless_quiet(tmp_path, monkeypatch):
    text = SMALL_RECIPE.format(trials=1).replace('kind = "heuristic"\nkappa = 1.0\ndelta = 1\n',
                                                 'kind = "noilc"\nq = 100.0\nr = 0.01\n')
    text += '\n[model]\nkind = "tf"\nnum = [0.09516]\nden = [1.0, -0.9048]\n' + QUIET_LOG
    recipe = write_recipe(tmp_path, text)
    monkeypatch.setattr(status, "DELAY", 0.0)           # every phase past 0 s: each is said
    loud = cli(["run", recipe, "--output", tmp_path / "loud"])
    assert_ok(loud)
    said = [line for line in loud.err.splitlines() if line.startswith("cosim: ")]
    if said[0].startswith("cosim: building the FMU"):     # the first use of this source's lti FMU builds it
        assert said.pop(0) == "cosim: building the FMU lti (FMI 2.0) ...", said
    assert said == ["cosim: building the [model] section's nominal model ...",
                    "cosim: forming and factoring the noilc learner's lifted maps (N = 101) ..."], loud.err
    quiet = cli(["run", recipe, "--output", tmp_path / "quiet", "-q"])
    assert_ok(quiet)
    assert quiet.err == ""
    assert not status.enabled                          # the API after it stays quiet


def test_a_sweep_states_its_reuse_and_a_single_run_shows_n_a(tmp_path):
    recipe = write_recipe(tmp_path, SMALL_RECIPE.format(trials=2) + QUIET_LOG)
    out = tmp_path / "sweep"
    single = cli(["sweep", recipe, "--runs", "1", "--output", out, "-q"])
    assert_ok(single)
    row = single.out.splitlines()[1]
    assert "nan" not in single.out and row.count("± n/a") == 3, single.out
    assert row.split()[4] == "n/a"                      # the variance over one run
    assert "n/a: a variance or standard error needs at least two runs" in single.out
    assert "reused" not in single.out
    again = cli(["sweep", recipe, "--runs", "3", "--output", out, "-q"])
    assert_ok(again)
    assert f"reused 1 of 3 runs (finished by an earlier sweep in {out}; --fresh runs them all again)" in again.out
    assert "n/a" not in again.out


def test_completion_scripts_complete_the_commands_and_options(tmp_path):
    outcome = cli(["completion", "bash"])
    assert_ok(outcome)
    script = tmp_path / "cosim.bash"
    script.write_text(outcome.out)
    probe = (f"source {script}\n"
             "complete_line() { COMP_WORDS=($1); COMP_CWORD=$(( ${#COMP_WORDS[@]} - 1 )); COMP_LINE=\"$1\"; "
             "COMP_POINT=${#COMP_LINE}; COMPREPLY=(); _shtab_cosim; echo \"${COMPREPLY[*]}\"; }\n"
             "complete -p cosim\ncomplete_line 'cosim ru'\ncomplete_line 'cosim run --fr'\n"
             "complete_line 'cosim view --we'\ncomplete_line 'cosim completion z'\n")
    result = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == ["complete -o bashdefault -F _shtab_cosim cosim", "run", "--fresh", "--web",
                                          "zsh"], result.stdout
    zsh = cli(["completion", "zsh"])
    assert_ok(zsh)
    assert zsh.out.startswith("#compdef cosim") and "--fresh" in zsh.out


@pytest.mark.parametrize("given, expected", [(None, "4"), ("20", "20")])
def test_a_recorded_run_lets_openblas_threads_sleep_unless_the_user_said_otherwise(given, expected):
    """Before numpy loads OpenBLAS, a run that records sets OPENBLAS_THREAD_TIMEOUT = 4 (its idle threads
    sleep at once instead of spinning 2^28 cycles on the recorder's core); a value the user set is kept,
    and once numpy is loaded (too late for OpenBLAS to read it) nothing is set."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_THREAD_TIMEOUT"}
    if given is not None:
        env["OPENBLAS_THREAD_TIMEOUT"] = given
    code = ("import os, sys; from cosim import cli; assert 'numpy' not in sys.modules; "
            "cli._share_cores_with_the_recorder(); print(os.environ.get('OPENBLAS_THREAD_TIMEOUT'))")
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert done.stdout.strip() == expected
    late = ("import os, sys, numpy; from cosim import cli; cli._share_cores_with_the_recorder(); "
            "print(os.environ.get('OPENBLAS_THREAD_TIMEOUT'))")
    env.pop("OPENBLAS_THREAD_TIMEOUT", None)
    done = subprocess.run([sys.executable, "-c", late], env=env, capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "None"
