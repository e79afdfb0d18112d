"""The ``cosim`` command line.  User errors print one line and exit with code 2.

Ctrl-C (SIGINT) and SIGTERM end any command within about two seconds with one line, exit code 130
or 143 (:func:`cosim.watchdog.stop_signals`): both raise in the main thread, an isolated FMU's
process group is killed on the way out, a native trial notices between chunks of samples, and an
in-process FMU stuck in one FMI call is left behind by ``os._exit`` after 1.5 s.  A run's completed
trials are on disk either way.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from .errors import EXIT_INTERRUPTED, EXIT_TERMINATED, CosimError


def _fmus_build(args) -> int:
    from .fmu import build as fmu_build

    names = args.names or fmu_build.bundled_plants()
    for name in names:
        fmu_build.check_plant_name(name)
    versions = [args.fmi] if args.fmi else list(fmu_build.FMI_VERSIONS)
    width = max(map(len, names))
    for name in names:
        for version in versions:
            result = fmu_build.build_fmu(name, version, force=args.force)
            state = "built" if result.compiled else "up to date"
            print(f"{name:{width}s} FMI {version}.0  {state:10s} {result.path}")
    return 0


def _fmus_list(args) -> int:
    from .fmu import build as fmu_build

    names = fmu_build.bundled_plants()
    width = max(len("plant"), *map(len, names))      # the name column as wide as the longest name
    print(f"{'plant':{width}s} {'FMI':8s} {'FMI 2.0':10s} {'FMI 3.0':10s} description")
    for name in names:
        table = fmu_build.load_table(name)
        states = [fmu_build.build_status(name, v) for v in fmu_build.FMI_VERSIONS]
        print(f"{name:{width}s} {'2.0 3.0':8s} {states[0]:10s} {states[1]:10s} {table.description}")
        for version, state in zip(fmu_build.FMI_VERSIONS, states):   # where a current build is
            if state == "current":
                root = fmu_build.source_root()
                path = fmu_build.fmu_cache_path(name, version, fmu_build.content_hash(name, version, root))
                print(f"{'':{width}s} FMI {version}.0 at {path}")
    return 0


def _run(args) -> int:
    from pathlib import Path

    from . import recording

    folder = None
    if args.fresh and (args.resume is not None or not args.output):
        raise CosimError("cosim run --fresh: expected RECIPE --output RUN_DIR, the run folder to replace (without "
                         "--output every run gets a folder of its own; --fresh and --resume exclude each other)")
    if args.resume is not None:
        from .folders import Folder

        resume = _resume_target(args)
        from .loop import check_simulated, recipe_of_run

        folder = Folder.reopen(resume, "run")
        try:
            check_simulated(folder)
            recipe, planned = recipe_of_run(folder)
        except BaseException:
            folder.release()
            raise
        trials, output = args.trials or planned, folder.path
    elif args.recipe:
        if args.spawn or args.connect or (not args.no_rerun and recording.wanted(args.recipe)):
            _share_cores_with_the_recorder()
            recording.prestart()    # rerun loads in the recording process while this one loads the rest
        from .recipe import load_recipe

        recipe, trials, output = load_recipe(args.recipe), args.trials, args.output
    else:
        raise CosimError("cosim run: expected a RECIPE file, or --resume RUN_DIR")
    if args.no_rerun:
        import dataclasses

        recipe = dataclasses.replace(recipe, log=dataclasses.replace(recipe.log, rerun=False))
    if recipe.log.rerun or args.spawn or args.connect:
        _share_cores_with_the_recorder()
        recording.prestart()
    from .loop import run_line, run_recipe
    from . import status, watchdog

    status.enabled = not args.quiet     # a line for a start phase past a second (an FMU's build, lifted maps)

    # what the watchdog prints if it must end the process while the FMU is stuck in native code: the
    # folder this process holds (a numbered one, once claimed), else the one it would have claimed
    base = folder.path if folder is not None else Path(output or recipe.run.output or Path("runs") / recipe.run.name)

    def holding() -> Path:
        from .folders import held

        return next(iter(held()), base)

    watchdog.describe = lambda signum: _stopped_line(signum == signal.SIGTERM, holding(), _landed(holding()))
    try:
        result = run_recipe(recipe, trials=trials, output=output, quiet=args.quiet, spawn=args.spawn,
                            connect=args.connect, resume=folder is not None, folder=folder, fresh=args.fresh)
    except KeyboardInterrupt as exc:   # Ctrl-C, or SIGTERM (watchdog.Terminated)
        terminated = isinstance(exc, watchdog.Terminated)
        print(_stopped_line(terminated, getattr(exc, "run_dir", None), getattr(exc, "trials_done", 0)),
              file=sys.stderr)
        return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
    except CosimError as exc:
        target, done = getattr(exc, "run_dir", None), getattr(exc, "trials_done", 0)
        if target is not None and done:
            raise type(exc)(f"{exc} — the {done} completed trial(s) are in {target} "
                            f"(cosim run --resume {target})") from None
        raise
    finally:
        status.enabled = False
    line = run_line(recipe.run.name, result)
    if folder is None and output is None and Path(result.output) != base:
        line += f" ({base} holds an earlier run)"
    sandbox = _sandbox_line(result.output)
    if sandbox and not args.quiet:
        print(sandbox)
    print(line if not result.exit_code else f"cosim: {line}", file=sys.stderr if result.exit_code else sys.stdout)
    return result.exit_code


def _resume_target(args):
    """The folder ``cosim run --resume`` continues: the one named, or, given a recipe (``--resume
    RECIPE`` or ``RECIPE --resume``), the latest run of that recipe, said on stderr."""
    from pathlib import Path

    named = args.resume or None
    if (named is not None and args.recipe) or args.output:
        raise CosimError("cosim run --resume RUN_DIR: the run's recipe and folder are the ones it ran with; "
                         "expected no RECIPE or --output beside it (RECIPE --resume alone continues the recipe's "
                         "latest run)")
    recipe_file = args.recipe or (named if named is not None and named.endswith(".toml") and Path(named).is_file()
                                  else None)
    if recipe_file is None:
        if named is None:
            raise CosimError("cosim run --resume: expected RUN_DIR (or a RECIPE, to continue its latest run)")
        return Path(named)
    target = _latest_of_recipe(recipe_file)
    print(f"cosim: resuming {target}, the latest run of {recipe_file}", file=sys.stderr)
    return target


def _latest_of_recipe(recipe_file):
    """The latest run folder of the recipe file (:func:`cosim.folders.latest_run`), or CosimError."""
    from pathlib import Path

    from .folders import latest_run
    from .recipe import load_recipe

    recipe = load_recipe(recipe_file)
    base = Path(recipe.run.output or Path("runs") / recipe.run.name)
    target = latest_run(base)
    if target is None:
        raise CosimError(f"{recipe_file}: no run of it in {base} (nor {base.name}-2, -3, ...); run it first: "
                         f"cosim run {recipe_file}")
    return target


def _sandbox_line(output) -> str | None:
    """``plant: sandbox: full (...)``: what an isolated FMU's sandbox got (summary.json's plant.sandbox);
    None for an FMU in cosim's own process, where no sandbox applies."""
    import json
    from pathlib import Path

    from .errors import CosimError
    from .fmu.sandbox import describe
    from .folders import read_settled

    try:   # the run's own read-back: no link followed (the run has released its folder)
        report = json.loads(read_settled(Path(output), "summary.json"))["plant"]["sandbox"]
    except (OSError, ValueError, KeyError, TypeError, CosimError):
        return None
    parts = report.get("components", {"plant": report}) if isinstance(report, dict) else {}
    lines = [f"{name}: {describe(r)}" for name, r in parts.items() if r.get("mode") in ("auto", "require", "off")]
    return "; ".join(lines) or None


def _stopped_line(terminated: bool, target, done: int) -> str:
    """The one line of a run stopped by SIGTERM or Ctrl-C: where its completed trials are."""
    kept = f"; the {done} completed trial(s) are in {target}; continue with: cosim run --resume {target}" \
        if target is not None and done else ""
    return f"cosim: {'terminated' if terminated else 'interrupted'}{kept}"


def _landed(run_dir) -> int:
    """Trial files in ``run_dir`` (each lands atomically, so every one counted is whole)."""
    try:
        return len(list((run_dir / "trials").glob("trial_*.parquet")))
    except OSError:
        return 0


def _grid(items: list[str]) -> dict:
    import tomllib

    grid = {}
    for item in items or []:
        key, sep, values = item.partition("=")
        if not sep or not key or not values:
            raise CosimError(f"--grid {item!r}: expected KEY=V1,V2,... (e.g. learner.alpha=0.1,0.5)")

        def value(text):
            try:
                return tomllib.loads(f"v = {text}")["v"]
            except tomllib.TOMLDecodeError:
                return text

        grid[key.strip()] = [value(v.strip()) for v in values.split(",")]
    return grid


def _sweep(args) -> int:
    from .api import sweep

    result = sweep(args.recipe, runs=args.runs, grid=_grid(args.grid), workers=args.workers,
                   scheduler=args.scheduler, output=args.output, trials=args.trials, quiet=args.quiet,
                   fresh=args.fresh)
    print(result.table)
    if result.reused:
        print(f"reused {result.reused} of {result.planned} runs (finished by an earlier sweep in {result.output}; --fresh runs "
              "them all again)")
    print(f"results in {result.output}")
    if result.failures:
        print(f"cosim sweep: {len(result.failures)} run(s) failed; the table covers the others. First: "
              f"{result.failures[0]}", file=sys.stderr)
        return 3
    return 0


def _analyze(args) -> int:
    import json

    from .analysis import Progress, analyze_recipe, format_report
    from .api import load_recipe

    # past 2 s, a line on a terminal's stderr says what is being computed; cleared before the report
    progress = Progress() if sys.stderr.isatty() else None
    try:
        report = analyze_recipe(load_recipe(args.recipe), progress=progress)
    finally:
        if progress is not None:
            progress.close()
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def _step(args) -> int:
    from . import manual

    if args.init:
        if args.run_dir or args.measured:
            raise CosimError("cosim step --init RECIPE --output RUN_DIR: expected no RUN_DIR or --measured beside it "
                             "(record trial 0 with a second call: cosim step RUN_DIR --measured FILE)")
        if not args.output:
            raise CosimError("cosim step --init RECIPE: expected --output RUN_DIR, the folder of the manual run")
        from .recipe import load_recipe

        run_dir = manual.init(load_recipe(args.init), args.output, trials=args.trials,
                              rerun=False if args.no_rerun else None, fresh=args.fresh)
        print(f"trial 0: apply {run_dir / manual.NEXT_CSV} (or .parquet), then: cosim step {run_dir} --measured FILE")
        return 0
    if not args.run_dir or not args.measured:
        raise CosimError("cosim step: expected RUN_DIR --measured FILE (or --init RECIPE --output RUN_DIR)")
    if args.output or args.trials is not None or args.fresh:
        raise CosimError("cosim step RUN_DIR: --output, --trials and --fresh belong to --init")
    out = manual.step(args.run_dir, args.measured, rerun=False if args.no_rerun else None, trial=args.trial)
    m = out["metrics"]
    z_rms = "not measured" if m.get("z_rms") is None else f"{m['z_rms']:.4g}"
    line = (f"trial {out['trial']}: learning RMS {m['e_rms']:.4g}, controlled RMS {z_rms}; "
            f"{out['status']}: {out['message']}")
    if out["next_input"] is not None:
        line += f"; apply {manual.NEXT_CSV} (or .parquet) next"
    elif out.get("verdict_message"):
        line += f"; {out['verdict_message']}"
    print(line)
    return manual.exit_code(out)


def _view(args) -> int:
    from pathlib import Path

    target, note = Path(args.run), None
    if target.is_file() and target.suffix == ".toml":     # a recipe: its latest run
        recipe_file, target = target, _latest_of_recipe(target)
        note = f"cosim: viewing {target}, the latest run of {recipe_file}"
    rrd = target / "run.rrd" if target.is_dir() else target
    if not rrd.is_file():
        raise CosimError(f"{target}: no rerun recording (expected {rrd}); run the recipe with [log] rerun = true")
    if args.web:
        return _serve_web(rrd, 9090 if args.port is None else args.port,
                          9876 if args.grpc_port is None else args.grpc_port, note)
    if args.port is not None or args.grpc_port is not None:
        raise CosimError("cosim view: --port and --grpc-port belong to --web (the web viewer's ports)")
    if sys.platform.startswith("linux") and not (_env("DISPLAY") or _env("WAYLAND_DISPLAY")):
        raise CosimError(f"cosim view: no display here (neither DISPLAY nor WAYLAND_DISPLAY is set) for rerun's "
                         f"viewer; serve it to a browser instead: cosim view --web {args.run}")
    if note:
        print(note, file=sys.stderr)
    return _native_viewer(rrd, args.run)


def _env(name: str) -> str:
    import os

    return os.environ.get(name, "")


def _native_viewer(rrd, shown) -> int:
    """rerun's native viewer on ``rrd``; one that cannot open a window (winit's EventLoopError: no
    display it can use) is one line offering ``--web``, not rerun's own report."""
    import collections
    import subprocess
    import threading

    tail = collections.deque(maxlen=40)      # the viewer's last words, for a failure's one line
    # a group of its own: ``python -m rerun`` starts rerun's binary, which must end with it
    viewer = subprocess.Popen([sys.executable, "-m", "rerun", str(rrd)], stderr=subprocess.PIPE, text=True,
                              errors="replace", start_new_session=True)
    reader = threading.Thread(target=lambda: tail.extend(viewer.stderr), daemon=True)
    reader.start()
    try:
        code = viewer.wait()
    except BaseException:             # Ctrl-C, SIGTERM: the viewer goes with cosim
        _end(viewer)
        raise
    reader.join(timeout=2)
    if code == 0:
        return 0
    said = "".join(tail)
    if "EventLoopError" in said or "winit" in said:
        raise CosimError(f"cosim view: rerun's viewer cannot open a window here (winit: EventLoopError); serve it "
                         f"to a browser instead: cosim view --web {shown}")
    last = next((line.strip() for line in reversed(tail) if line.strip()), "no message")
    raise CosimError(f"cosim view: rerun's viewer ended with exit code {code}: {last[:200]}")


def _end(process, grace: float = 2.0) -> None:
    """Stop a child started in a process group of its own, and everything it started: SIGTERM to
    the group, then SIGKILL after ``grace`` seconds."""
    import os
    import subprocess

    def signal_group(signum) -> None:
        try:
            os.killpg(process.pid, signum)
        except (ProcessLookupError, PermissionError):
            pass

    signal_group(signal.SIGTERM)
    try:
        process.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        pass
    signal_group(signal.SIGKILL)          # what is left of the group (rerun's binary, if its wrapper went first)
    process.wait()


def _serve_web(rrd, port: int, grpc_port: int, note: str | None = None) -> int:
    """rerun's web viewer for ``rrd``, served on localhost only (HTTP on ``port``, the recording
    over gRPC on ``grpc_port``) until Ctrl-C or SIGTERM; the URL is printed (README: ssh -L)."""
    import os
    import socket
    import subprocess
    import time
    from urllib.parse import quote

    for number, flag in ((port, "--port"), (grpc_port, "--grpc-port")):
        if not 1 <= number <= 65535:
            raise CosimError(f"cosim view {flag}: expected a port number in [1, 65535] but was {number}")
    if port == grpc_port:
        raise CosimError(f"cosim view: --port and --grpc-port are both {port}: expected two different ports")
    for number, flag in ((port, "--port"), (grpc_port, "--grpc-port")):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            try:
                probe.bind(("127.0.0.1", number))
            except OSError:
                raise CosimError(f"cosim view --web: port {number} on localhost is in use: choose another with "
                                 f"{flag} N") from None
    if note:
        print(note, file=sys.stderr)
    env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "warn")}   # not rerun's INFO lines
    server = subprocess.Popen([sys.executable, "-m", "rerun", str(rrd), "--serve-web", "--bind", "127.0.0.1",
                               "--web-viewer-port", str(port), "--port", str(grpc_port)], env=env,
                              stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while not _answers(port):
            if server.poll() is not None:
                raise CosimError(f"cosim view --web: rerun's web server ended with exit code {server.returncode} "
                                 "before it answered")
            if time.monotonic() > deadline:
                raise CosimError(f"cosim view --web: rerun's web server did not answer on port {port} within 30 s")
            time.sleep(0.1)
        url = f"http://localhost:{port}/?url={quote(f'rerun+http://localhost:{grpc_port}/proxy', safe='')}"
        # the hint first: whoever reads the URL line and stops the server at once has had the hint too
        print(f"cosim: open the URL below in a browser; from another machine first: ssh -L {port}:localhost:{port} "
              f"-L {grpc_port}:localhost:{grpc_port} THIS_HOST; Ctrl-C stops it", file=sys.stderr, flush=True)
        print(f"serving {rrd} at {url}", flush=True)
        code = server.wait()
    finally:
        _end(server)
    if code != 0:
        raise CosimError(f"cosim view --web: rerun's web server ended with exit code {code}")
    return 0


def _answers(port: int) -> bool:
    import socket

    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def _compare(args) -> int:
    from pathlib import Path

    from .compare import compare_runs, default_output

    output = args.output if args.output is not None else default_output([Path(r) for r in args.runs])
    comparison = compare_runs(args.runs, output)
    print(comparison.table)
    print(f"convergence in {comparison.png} and {comparison.rrd}")
    return 0


def _export(args) -> int:
    from .export import export_run

    exported = export_run(args.run, args.format, args.output)
    if exported.note:
        print(f"cosim: note: {exported.note}", file=sys.stderr)
    print(f"{args.run}: {len(exported.files)} {args.format} file(s) in {exported.output}")
    return 0


def _inspect(args) -> int:
    from .fmu.inspect import format_inspection, inspect_fmu
    from .fmu.sandbox import describe, probe

    inspection = inspect_fmu(args.fmu, fmi_version=args.fmi)
    sandbox = "when isolated ([plant] isolate), " + describe(probe()).removeprefix("sandbox: ")
    print(format_inspection(inspection, sandbox=sandbox))
    return 0


def _machine_serve(args) -> int:
    from .machine.serve import serve

    return serve(args.target, endpoint=args.endpoint, samples=args.samples, fmi=args.fmi)


def _bench(args) -> int:
    from .bench import run

    return run(quick=args.quick, out=lambda line: print(line, flush=True))


#: what the shell completes for each argument (by its dest): a file, or a folder
_COMPLETE_FILES = {"recipe", "measured", "init", "fmu", "run"}
_COMPLETE_FOLDERS = {"output", "resume", "run_dir"}


def _completion(args) -> int:
    """The shell's completion script for ``cosim`` (shtab, from this very parser), on stdout."""
    import shtab

    parser = build_parser()

    def mark(p: argparse.ArgumentParser) -> None:
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for child in action.choices.values():
                    mark(child)
            elif action.dest in _COMPLETE_FILES:
                action.complete = shtab.FILE
            elif action.dest in _COMPLETE_FOLDERS:
                action.complete = shtab.DIRECTORY

    mark(parser)
    sys.stdout.write(shtab.complete(parser, shell=args.shell))
    return 0


class _OneLineParser(argparse.ArgumentParser):
    """A command-line mistake is a user error like any other: one line on stderr, exit 2 (argparse
    would print the whole usage first)."""

    def error(self, message: str):
        command = self.prog.removeprefix("cosim").strip()     # "run", "fmus build"; "" for cosim itself
        self.exit(2, f"cosim: error: {command + ': ' if command else ''}{_one_line(message)} "
                     f"(see {self.prog} --help)\n")


def _version() -> str:
    """``cosim X.Y.Z``, from the installed package's metadata."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"cosim {version('cosim')}"
    except PackageNotFoundError:        # a source tree that was never installed
        return "cosim (version unknown: not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineParser(prog="cosim", description="Iterative learning control on FMU plants.")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a recipe's ILC trials and log them")
    run.add_argument("recipe", nargs="?", help="recipe file (TOML)")
    run.add_argument("--resume", metavar="RUN_DIR", nargs="?", const="",
                     help="continue an interrupted run from its last completed trial (RECIPE --resume: the "
                     "recipe's latest run)")
    run.add_argument("--trials", type=int, help="number of trials (overrides [run] trials)")
    run.add_argument("--output", help="output folder (overrides [run] output; default: [run] output or "
                     "runs/<name>, or the next free runs/<name>-2, -3, ... when that holds a run)")
    run.add_argument("--fresh", action="store_true", help="with --output: replace the run that folder holds")
    run.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sink = run.add_mutually_exclusive_group()
    sink.add_argument("--spawn", action="store_true", help="stream to a new rerun viewer instead of run.rrd")
    sink.add_argument("--no-rerun", action="store_true",
                      help="write no run.rrd this time (overrides [log] rerun; the results are the same)")
    sink.add_argument("--connect", metavar="URL", help="stream to a running rerun viewer (gRPC URL)")
    run.set_defaults(func=_run)

    sweep = sub.add_parser("sweep", help="Monte-Carlo runs and parameter grids, locally or on Dask")
    sweep.add_argument("recipe", help="recipe file (TOML)")
    sweep.add_argument("--runs", type=int, help="Monte-Carlo runs per point (overrides [sweep] runs)")
    sweep.add_argument("--grid", action="append", metavar="KEY=V1,V2",
                       help="sweep a recipe key over values (repeatable: the Cartesian product)")
    sweep.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    sweep.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask cluster (e.g. tcp://host:8786)")
    sweep.add_argument("--trials", type=int, help="trials per run (overrides [run] trials)")
    sweep.add_argument("--output", help="output folder (default runs/<name>-sweep); a rerun of the same sweep "
                       "reuses its finished runs")
    sweep.add_argument("--fresh", action="store_true", help="discard the folder's earlier runs and start over")
    sweep.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(func=_sweep)

    analyze = sub.add_parser("analyze", help="will the recipe's design converge? (Theorems 1-2, condition (11))")
    analyze.add_argument("recipe", help="recipe file (TOML)")
    analyze.add_argument("--json", action="store_true", help="print the report as JSON")
    analyze.set_defaults(func=_analyze)

    step = sub.add_parser("step", help="manual iterations: record a measured trial, write the next input")
    step.add_argument("run_dir", nargs="?", metavar="RUN_DIR", help="the manual run's folder")
    step.add_argument("--measured", metavar="FILE", help="CSV or Parquet: the measured outputs y (and, where "
                      "measured, the controlled outputs z) by FMU variable name, one row per sample")
    step.add_argument("--trial", type=int, help="the trial number FILE is (refused unless it is the run's next)")
    step.add_argument("--init", metavar="RECIPE", help="start a manual run of RECIPE and write u_0")
    step.add_argument("--output", help="with --init: the run folder")
    step.add_argument("--trials", type=int, help="with --init: trials planned (overrides [run] trials)")
    step.add_argument("--fresh", action="store_true", help="with --init: replace the simulated run --output holds")
    step.add_argument("--no-rerun", action="store_true", help="write no run.rrd (overrides [log] rerun)")
    step.set_defaults(func=_step)

    view = sub.add_parser("view", help="open a run's recording in the rerun viewer")
    view.add_argument("run", metavar="RUN", help="run folder, a .rrd file, or a recipe (its latest run)")
    view.add_argument("--web", action="store_true", help="serve rerun's web viewer on localhost instead of opening "
                      "a window (a machine without a display; ssh -L from your own)")
    view.add_argument("--port", type=int, help="with --web: the viewer's HTTP port (default 9090)")
    view.add_argument("--grpc-port", type=int, help="with --web: the port the recording is served on to the page "
                      "(default 9876)")
    view.set_defaults(func=_view)

    compare = sub.add_parser("compare", help="runs side by side: convergence chart and recording, final metrics, "
                             "verdicts, the recipe keys that differ")
    compare.add_argument("runs", nargs="+", metavar="RUN", help="two or more run folders")
    compare.add_argument("--output", help="folder for compare.png and compare.rrd (default: compare-A-vs-B beside "
                         "the first run)")
    compare.set_defaults(func=_compare)

    export = sub.add_parser("export", help="a run's signals (named by FMU variable, with units), metrics and "
                            "verdict as CSV, MATLAB .mat or Parquet")
    export.add_argument("run", metavar="RUN", help="the run folder")
    export.add_argument("--format", required=True, choices=("csv", "mat", "parquet"), help="the files to write")
    export.add_argument("--output", help="the folder to write into (default: RUN-FORMAT beside the run)")
    export.set_defaults(func=_export)

    inspect = sub.add_parser("inspect", help="what an FMU offers, and a [plant] table to paste into a recipe")
    inspect.add_argument("fmu", metavar="FMU", help="a .fmu file or a bundled plant name")
    inspect.add_argument("--fmi", type=int, choices=(2, 3), help="which build of a bundled plant (default 2)")
    inspect.set_defaults(func=_inspect)

    fmus = sub.add_parser("fmus", help="build and list the bundled plant FMUs")
    fmus_sub = fmus.add_subparsers(dest="fmus_command", required=True)
    build = fmus_sub.add_parser("build", help="compile bundled plant FMUs into the cache (only what changed)")
    build.add_argument("names", nargs="*", metavar="NAME", help="plants to build (default: all)")
    build.add_argument("--fmi", type=int, choices=(2, 3), help="only this FMI version (default: both)")
    build.add_argument("--force", action="store_true", help="compile even when the cache is current")
    build.set_defaults(func=_fmus_build)
    listing = fmus_sub.add_parser("list", help="each bundled plant, its FMI versions and build state")
    listing.set_defaults(func=_fmus_list)

    machine = sub.add_parser("machine", help="the live machine over OPC UA (a recipe's [machine] table)")
    machine_sub = machine.add_subparsers(dest="machine_command", required=True)
    serve = machine_sub.add_parser("serve", help="serve an FMU as an OPC UA machine with a [machine] table's "
                                   "handshake (the recipe's nodes and disturbances), until Ctrl-C")
    serve.add_argument("target", metavar="RECIPE_OR_FMU", help="a recipe (its [machine] nodes, [plant], reference "
                       "length and [disturbance]) or an FMU (default node names, --samples)")
    serve.add_argument("--endpoint", metavar="URL", help="where to listen (default: the recipe's [machine] endpoint, "
                       "else opc.tcp://127.0.0.1:4840/cosim)")
    serve.add_argument("--samples", type=int, metavar="N", help="samples per repetition (an FMU's; a recipe's "
                       "reference gives it)")
    serve.add_argument("--fmi", type=int, choices=(2, 3), help="which build of a bundled plant (an FMU target)")
    serve.set_defaults(func=_machine_serve)

    bench = sub.add_parser("bench", help="measure trial stepping, learner updates and logging, as ratios")
    bench.add_argument("--quick", action="store_true", help="small trials and N only (well under a minute)")
    bench.set_defaults(func=_bench)

    completion = sub.add_parser("completion", help="print the shell's tab-completion script (README: Shell "
                                "completion)")
    completion.add_argument("shell", choices=("bash", "zsh", "tcsh"), help="the shell to complete in")
    completion.set_defaults(func=_completion)
    return parser


def _one_line(text: str) -> str:
    """A message as one line: a newline or other control character that came from the input (a key, a
    file name, an FMU's log) is shown escaped, so an error is always exactly one line on stderr."""
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning is one line, ``cosim: warning: ...``, not Python's two with a source line."""
    text = str(message)
    text = text[len("cosim: "):] if text.startswith("cosim: ") else f"{category.__name__}: {text}"
    print(f"cosim: warning: {_one_line(text)}", file=file or sys.stderr)


#: The arguments that name files or folders, checked against the system's path limits before any is used.
_PATH_ARGUMENTS = {"recipe": "RECIPE", "output": "--output", "run_dir": "RUN_DIR", "measured": "--measured",
                   "init": "--init", "run": "RUN", "fmu": "FMU", "resume": "--resume",
                   "target": "RECIPE_OR_FMU"}


def _check_path_arguments(args) -> None:
    """A path argument longer than the system allows is one line naming the limit (never ``[Errno 36]``
    with the whole path echoed)."""
    from .paths import check_length

    for name, shown in _PATH_ARGUMENTS.items():
        value = getattr(args, name, None)
        if isinstance(value, str) and value:
            check_length(value, shown, CosimError)


def _share_cores_with_the_recorder() -> None:
    """OpenBLAS's idle threads sleep at once in a run that records, instead of spinning.

    The recording process takes a core from the start (cosim.recording's prestart).  OpenBLAS's threads
    spin for 2^28 cycles after each call by default (OPENBLAS_THREAD_TIMEOUT, the log2 of that, clamped
    to [4, 30]; OpenMathLib/OpenBLAS#5171): after the small products of a trial that burnt 0.7 s of CPU
    in gantry_fnoilc's 1.4 s run and took the recorder's core, +13 % wall time with the recording.  At
    2^4 they sleep at once: +4 %, while a large factorization (gantry_noilc's 3 x 2000 Cholesky) still
    uses every thread (one thread, OPENBLAS_NUM_THREADS=1, cost that run 0.35 s).  Read when numpy or
    scipy loads OpenBLAS, so only before that; a user's own setting is kept."""
    if "numpy" not in sys.modules and "scipy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from .watchdog import Terminated, stop_signals

    import warnings

    try:
        _check_path_arguments(args)
        with stop_signals(), warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return args.func(args)
    except CosimError as exc:
        # a machine's node check says every mismatch, one line each (cosim.machine.opcua.MachineMismatch)
        for line in getattr(exc, "lines", None) or [str(exc)]:
            print(f"cosim: error: {_one_line(str(line))}", file=sys.stderr)
        return exc.exit_code
    except Terminated:
        print("cosim: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print("cosim: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:        # e.g. cosim inspect X | head: the reader has what it wanted
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:  # a bug in cosim, not the user's fault: still one line, the trace on request
        import os
        import traceback

        if os.environ.get("COSIM_TRACEBACK"):
            traceback.print_exc()
        print(f"cosim: internal error: {type(exc).__name__}: {exc} (set COSIM_TRACEBACK=1 for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())


def console() -> None:
    """The ``cosim`` command: :func:`main`, then an exit that skips the interpreter's teardown.

    Every file a command writes is closed (and synced) before :func:`main` returns, and every
    process it started has been waited for; what remains at exit is freeing the modules of numpy,
    pyarrow, matplotlib and fmpy, 0.1-0.2 s that a short run would otherwise spend after its work
    is done.  The exit handlers still run, then the streams are flushed and the process ends with
    main's code.  ``python -m cosim`` ends the same way; tests call :func:`main` itself."""
    import atexit
    import os

    code = main()
    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_handlers is None:        # not CPython: the ordinary exit
        raise SystemExit(code)
    run_exit_handlers()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a closed or broken pipe: nothing more can be said on it
            pass
    os._exit(code if isinstance(code, int) else 1)
