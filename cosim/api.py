"""The Python API of cosim (re-exported by :mod:`cosim`): what the command line does, as functions.

Importing it is light (no pandas, SciPy's signal module, fmpy or rerun); each function imports what
it needs when called, and pandas only where a DataFrame is returned.
"""

from __future__ import annotations

import copy
from pathlib import Path

__all__ = ["load_recipe", "run", "sweep", "analyze", "open_plant", "compare", "export", "Run", "Sweep", "Session"]


# --- argument checks: every public function checks its arguments up front, before it reads a file or
# creates a folder, and refuses a wrong one with a one-line cosim.errors.RecipeError

def _whole(value, name: str, low: int = 1, high: int | None = None, optional: bool = True):
    """``value`` if it is a whole number (an int, not a bool) in [low, high] (or None when optional)."""
    from .errors import RecipeError

    if value is None and optional:
        return None
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise RecipeError(f"{name}: expected a whole number (an int) but was {_shown(value)}")
    value = int(value)
    if value < low or (high is not None and value > high):
        bound = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise RecipeError(f"{name}: expected a whole number {bound} but was {value}")
    return value


def _flag(value, name: str, optional: bool = True):
    from .errors import RecipeError

    if value is None and optional:
        return None
    if not isinstance(value, bool):
        raise RecipeError(f"{name}: expected True or False but was {_shown(value)}")
    return value


def _text(value, name: str, optional: bool = True):
    from .errors import RecipeError

    if value is None and optional:
        return None
    if not isinstance(value, str):
        raise RecipeError(f"{name}: expected a string but was {_shown(value)}")
    return value


def _folder(value, name: str):
    """An output folder argument: None, a str or an os.PathLike, within the system's path limits."""
    from .errors import RecipeError

    if value is None:
        return None
    import os

    if isinstance(value, bytes) or not isinstance(value, (str, os.PathLike)):
        raise RecipeError(f"{name}: expected a folder path (a str or os.PathLike) but was {_shown(value)}")
    from .folders import check_output_path

    return check_output_path(os.fspath(value), name)


def _shown(value) -> str:
    text = repr(value)
    text = text if len(text) <= 60 else text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def _check_keys(table, where: str) -> None:
    """Every key of a recipe dict, at any depth, is a string (as in TOML): an int key would be
    neither matched nor reported by the sections' checks."""
    from .errors import RecipeError

    if isinstance(table, dict):
        for key, value in table.items():
            if not isinstance(key, str):
                raise RecipeError(f"{where}: key {_shown(key)}: expected a string key (a recipe's keys are TOML "
                                  "names)")
            _check_keys(value, f"{where}.{key}" if where != "<dict>" else f"<dict>: [{key}]")
    elif isinstance(table, (list, tuple)):
        for i, value in enumerate(table):
            _check_keys(value, f"{where}[{i}]")


def _check_grid(grid) -> dict | None:
    """A sweep's extra grid: {dotted recipe key (str): non-empty list of values}."""
    from .errors import RecipeError

    if grid is None:
        return None
    if not isinstance(grid, dict):
        raise RecipeError(f"grid: expected a dict {{'section.key': [values]}} but was {_shown(grid)}")
    out = {}
    for key, values in grid.items():
        if not isinstance(key, str) or not key:
            raise RecipeError(f"grid: key {_shown(key)}: expected a dotted recipe key such as 'learner.kappa'")
        if not isinstance(values, (list, tuple)):
            raise RecipeError(f"grid['{key}']: expected a non-empty list of values but was {_shown(values)} (a "
                              f"single value: give [{values!r}])")
        if not values:
            raise RecipeError(f"grid['{key}']: expected a non-empty list of values but the list is empty")
        out[key] = list(values)
    return out


def load_recipe(recipe, *, base=None):
    """Read and check a recipe.

    Parameters
    ----------
    recipe : str, os.PathLike, dict or Recipe
        A recipe file (TOML), or the same tables as a Python dict (``{"plant": {...}, "reference":
        {...}, "learner": {...}, ...}``), checked by the same code with the same one-line
        :class:`cosim.errors.RecipeError` messages (a dict's label is ``<dict>``).  A
        :class:`cosim.recipe.Recipe` is returned as it is.
    base : str or os.PathLike, optional
        For a dict: the folder that relative file names in it (an FMU path, a data file) are
        relative to; default the current folder.

    Returns
    -------
    Recipe
        The checked, frozen recipe (``recipe.raw`` holds the tables as given).

    Raises
    ------
    cosim.errors.RecipeError
        One line naming the file (or ``<dict>``), the section and key, expected against found; a
        key that is not a string, at any depth of a dict, names its place (``<dict>: [plant]: key 1``).
    """
    from .errors import RecipeError
    from .recipe import Recipe, load_recipe as _load, recipe_from_dict

    if isinstance(recipe, Recipe):
        return recipe
    if base is not None:
        _folder(base, "base")
    if isinstance(recipe, dict):
        _check_keys(recipe, "<dict>")
        raw = copy.deepcopy(recipe)
        run = raw.get("run") if isinstance(raw.get("run"), dict) else {}
        name = run.get("name") if isinstance(run.get("name"), str) and run.get("name") else "recipe"
        path = Path(base if base is not None else ".") / f"{name}.toml"
        label = str(path)
        try:
            return recipe_from_dict(raw, path)
        except RecipeError as exc:
            text = str(exc)
            raise RecipeError("<dict>" + text[len(label):] if text.startswith(label) else text) from None
    if isinstance(recipe, (str, Path)) or hasattr(recipe, "__fspath__"):
        return _load(recipe)
    raise RecipeError(f"recipe: expected a file path, a dict of tables or a Recipe but found "
                      f"{type(recipe).__name__}")


class Run:
    """A finished (or stopped) run: its numbers, read from its folder.

    Parameters
    ----------
    output : str or os.PathLike
        The run folder; ``Run(folder)`` opens any run folder ``cosim run`` or ``cosim step`` wrote.
    status, message : str, optional
        How the run ended (default: as its ``summary.json`` says).
    exit_code : int, default 0
        What ``cosim run`` exits with.
    result : cosim.loop.RunResult, optional
        The loop's own result, when this process ran the run.

    Attributes
    ----------
    status : str
        ``completed``, ``converged``, ``diverged`` or ``waiting`` (a manual run between trials).
    message : str
        One line on how the run ended.
    output : pathlib.Path
        The run folder (trial files, ``metrics.parquet``, ``summary.json``, ``run.rrd``).
    exit_code : int
        What ``cosim run`` exits with: 0, 3 for a diverged run, 5 for one whose learning is not
        converging.
    verdict : str or None
        Whether the learning worked (see :attr:`verdict`).
    """

    def __init__(self, output, status: str | None = None, message: str | None = None, exit_code: int = 0,
                 result=None):
        self.output = _folder(output, "output")
        if self.output is None:
            from .errors import ResultsError

            raise ResultsError("output: expected a run folder but was None")
        summary = self.summary if status is None else None
        self.status = status if status is not None else summary.get("status")
        self.message = message if message is not None else summary.get("message")
        self.exit_code = exit_code
        self.result = result            # the cosim.loop.RunResult, when this process ran it

    def __repr__(self) -> str:
        return f"Run({str(self.output)!r}, status={self.status!r}, trials={self.trials})"

    @property
    def summary(self) -> dict:
        """``summary.json`` as a dict: the recipe, plant, learner, status and per-trial metrics.

        Raises
        ------
        cosim.errors.ResultsError
            The folder is no run folder (missing, or without a readable ``summary.json``): one line.
        """
        import json

        from .folders import Folder

        folder = Folder.reopen(self.output, "run")
        try:
            return json.loads(folder.verified("summary.json"))    # checked against the manifest
        finally:
            folder.release()

    @property
    def verdict(self) -> str | None:
        """``converged``, ``converging``, ``not converging``, ``diverged`` or ``too short`` (see
        :mod:`cosim.verdict`; summary.json's ``verdict_message`` and ``verdict_basis`` say why), None for a
        run that did not end."""
        if self.result is not None:
            return self.result.verdict.verdict if self.result.verdict is not None else None
        return self.summary.get("verdict")

    @property
    def trials(self) -> int:
        """How many trials the folder holds."""
        return int(self.summary.get("trials_done", 0))

    @property
    def metrics(self):
        """The per-trial metrics as a pandas DataFrame, one row per trial (``trial``, ``e_rms``,
        ``z_rms``, ``e_V2``, ...; see :func:`cosim.loop.trial_metrics`)."""
        import pandas as pd

        return pd.DataFrame(self.summary.get("metrics", []))

    def _trial_bytes(self, k: int) -> bytes:
        from .folders import Folder
        from .results import trial_file

        folder = Folder.reopen(self.output, "run")
        try:
            return folder.verified(trial_file(k))
        finally:
            folder.release()

    def trial(self, k: int):
        """Trial ``k``'s signals as a pandas DataFrame.

        Parameters
        ----------
        k : int
            The trial number, from 0.

        Returns
        -------
        pandas.DataFrame
            One row per sample: ``trial``, ``sample``, ``time`` and per channel c ``r[c]``,
            ``u[c]``, ``y[c]``, ``z[c]``, ``e[c]``, ``e_z[c]`` (and ``d[c]``, ``n[c]``), and every
            raw FMU output as ``out:<name>`` — the trial file, checked against its checksum.
        """
        import io

        import pandas as pd

        return pd.read_parquet(io.BytesIO(self._trial_bytes(k)))

    def arrays(self, k: int) -> dict:
        """Trial ``k``'s signals as NumPy arrays.

        Parameters
        ----------
        k : int
            The trial number, from 0.

        Returns
        -------
        dict
            ``{"r": (N, c), "u": (N, c), "y": ..., "e": ..., "time": (N,), "outputs": {name: (N,)}}``.
        """
        from .results import decode_trial, trial_file

        return decode_trial(self._trial_bytes(k), k, str(self.output / trial_file(k)))

    def plot(self, path=None):
        """The run's convergence: RMS of the learning and controlled errors against iteration (log scale).

        Parameters
        ----------
        path : str or os.PathLike, optional
            Also write the picture there as PNG (a file of that name is replaced; a link is refused).

        Returns
        -------
        matplotlib.figure.Figure
            The figure (``errors.png``'s picture), of its own: no pyplot state is touched.

        Raises
        ------
        cosim.errors.ResultsError
            The folder's summary.json is missing or changed since cosim wrote it, or ``path``
            cannot be written: one line.
        """
        from .results import convergence_figure, plot_png

        target = _folder(path, "path")
        summary = self.summary
        figure = convergence_figure(summary.get("metrics") or [], f"{self.output.name}: {self.status}")
        if target is not None:
            from .export import write_file

            write_file(target, plot_png([], "", figure=figure))
        return figure

    def export(self, format: str, output=None):
        """Export the run for other tools (``cosim export``): :func:`export` of this run.

        Parameters
        ----------
        format : {"csv", "mat", "parquet"}
            The files to write.
        output : str or os.PathLike, optional
            The folder to write into (default: ``<run>-<format>`` beside the run folder).

        Returns
        -------
        cosim.export.Exported
            ``output``, ``files`` and ``note`` (see :func:`export`).
        """
        return export(self.output, format, output)


def run(recipe, trials: int | None = None, output=None, *, quiet: bool = True, rerun: bool | None = None,
        spawn: bool = False, connect: str | None = None, fresh: bool = False) -> Run:
    """Run a recipe's ILC trials and store them in a run folder.

    A run never replaces an earlier one unasked.  With no ``output`` it goes to ``[run] output``
    (else ``runs/<name>``), or, when that folder holds a run already, to the next free numbered
    folder beside it (``runs/<name>-2``, ``-3``, ...): ``Run.output`` says which, and the
    highest-numbered is the latest (:func:`cosim.folders.latest_run`).  An explicit ``output`` that
    holds a run is refused unless ``fresh``.

    Parameters
    ----------
    recipe : str, os.PathLike, dict or Recipe
        What :func:`load_recipe` accepts.
    trials : int, optional
        Number of trials (default ``[run] trials``).
    output : str or os.PathLike, optional
        The run folder (default: see above).
    quiet : bool, default True
        False: a progress line on stderr.
    rerun : bool, optional
        Override ``[log] rerun`` (False: no ``run.rrd``; the results are the same).
    spawn, connect
        Stream the recording to a new rerun viewer, or to the one at the gRPC URL ``connect``.
    fresh : bool, default False
        Replace the run that ``output`` holds (its files, as its manifest lists them, are removed
        first; trials measured on a machine never are).

    Returns
    -------
    Run
        The run: ``status``, ``metrics`` (DataFrame), ``trial(k)``, ``summary``, ``output``.
        A diverged run is returned (``status == "diverged"``, ``exit_code == 3``), not raised; so is
        one whose learning is not converging (``verdict == "not converging"``, ``exit_code == 5``).

    Raises
    ------
    cosim.errors.RecipeError
        An argument of the wrong type or range (``trials`` not a whole number >= 1, ``output`` not a
        path, a flag not a bool): one line, raised before anything is read or created.
    cosim.errors.ResultsError
        ``output`` holds a run and ``fresh`` is False (exit code 2): one line naming ``fresh``.
    cosim.errors.CosimError
        A bad recipe, a plant that fails, results that cannot be written: one line.
    """
    import dataclasses

    from .loop import run_recipe

    trials = _whole(trials, "trials")
    output = _folder(output, "output")
    _flag(quiet, "quiet", optional=False)
    _flag(rerun, "rerun")
    _flag(spawn, "spawn", optional=False)
    _text(connect, "connect")
    _flag(fresh, "fresh", optional=False)
    if fresh and output is None:
        from .errors import RecipeError

        raise RecipeError("fresh: expected an output folder to replace (without output every run gets a folder "
                          "of its own)")
    recipe = load_recipe(recipe)
    if rerun is not None:
        recipe = dataclasses.replace(recipe, log=dataclasses.replace(recipe.log, rerun=rerun))
    if recipe.log.rerun or spawn or connect:
        from . import recording

        recording.prestart()
    result = run_recipe(recipe, trials=trials, output=Path(output) if output is not None else None, quiet=quiet,
                        spawn=spawn, connect=connect, fresh=fresh)
    return Run(result.output, result.status, result.message, result.exit_code, result)


class Sweep:
    """A finished sweep: its statistics per point, and its folder.

    Parameters
    ----------
    result : cosim.sweep.SweepResult
        What :func:`cosim.sweep.run_sweep` returned.

    Attributes
    ----------
    output : pathlib.Path
        The sweep folder.
    points : list
        The grid points (each with its ``overrides``).
    failures : list of str
        One line per run that failed.
    table : str
        The text table ``cosim sweep`` prints.
    reused, planned : int
        Runs read back from the folder's earlier job files (a rerun of the same sweep), not run
        again; of ``planned`` (points x runs) in all.
    """

    def __init__(self, result):
        self.output, self.points, self.failures, self.table = result.output, result.points, result.failures, \
            result.table
        self.reused, self.planned = result.reused, result.planned
        self._stats = result.stats

    def __repr__(self) -> str:
        return f"Sweep({str(self.output)!r}, points={len(self.points)}, failures={len(self.failures)})"

    @property
    def stats(self):
        """The statistics per point as a pandas DataFrame (the rows of the printed table)."""
        import pandas as pd

        return pd.DataFrame(self._stats)


def sweep(recipe, *, runs: int | None = None, grid: dict | None = None, workers: int = 1,
          scheduler: str | None = None, output=None, trials: int | None = None, quiet: bool = True,
          fresh: bool = False) -> Sweep:
    """Monte-Carlo runs and parameter grids of a recipe (what ``cosim sweep`` does).

    Parameters
    ----------
    recipe : str, os.PathLike, dict or Recipe
        What :func:`load_recipe` accepts; its ``[sweep]`` table gives the grid and runs.
    runs : int, optional
        Monte-Carlo runs per point (default ``[sweep] runs``).
    grid : dict, optional
        ``{"learner.kappa": [0.5, 1.0], ...}``: recipe keys swept over values, the Cartesian
        product with the recipe's own grid.
    workers : int, default 1
        Local worker processes.
    scheduler : str, optional
        A Dask scheduler's address (``tcp://host:8786``) to run on instead.
    output : str or os.PathLike, optional
        The sweep folder (default ``runs/<name>-sweep``); finished runs of the same sweep are reused.
    trials : int, optional
        Trials per run (default ``[run] trials``).
    quiet : bool, default True
        False: a progress line on stderr.
    fresh : bool, default False
        Discard the folder's earlier runs.

    Returns
    -------
    Sweep
        ``stats`` (DataFrame), ``table``, ``failures``, ``output``.

    Raises
    ------
    cosim.errors.RecipeError
        An argument of the wrong type or range (``runs``/``workers``/``trials`` not whole numbers in
        range, a ``grid`` that is not ``{str: non-empty list}``, ``output`` not a path): one line,
        raised before anything is read or created.
    cosim.errors.CosimError
        A bad recipe, a sweep folder that cannot be used: one line.
    """
    from .recipe import MAX_RUNS
    from .sweep import MAX_WORKERS, check_scheduler_address, run_sweep

    runs = _whole(runs, "runs", 1, MAX_RUNS)
    grid = _check_grid(grid)
    workers = _whole(workers, "workers", 1, MAX_WORKERS, optional=False)
    _text(scheduler, "scheduler")
    output = _folder(output, "output")
    trials = _whole(trials, "trials")
    _flag(quiet, "quiet", optional=False)
    _flag(fresh, "fresh", optional=False)
    if scheduler is not None:
        check_scheduler_address(scheduler)
    result = run_sweep(load_recipe(recipe), runs=runs, grid=grid, workers=workers, scheduler=scheduler,
                       output=Path(output) if output is not None else None, trials=trials, quiet=quiet, fresh=fresh)
    return Sweep(result)


def compare(*runs, output=None):
    """Compare runs: their convergence, final metrics and verdicts, and the recipe keys that differ
    (what ``cosim compare`` does).

    Parameters
    ----------
    *runs : str, os.PathLike or Run
        Two or more run folders (a single list of them is taken too).
    output : str or os.PathLike, optional
        Write ``compare.png`` and ``compare.rrd`` into this folder (created if missing); default:
        write nothing.

    Returns
    -------
    cosim.compare.Comparison
        ``rows`` (per run: status, trials, final ``e_rms`` and ``z_rms``, ``verdict``),
        ``differences`` ({flattened recipe key: value per run, None where unset}), ``curves``,
        ``table`` (the printed text), ``png`` and ``rrd`` (their paths, or None).

    Raises
    ------
    cosim.errors.RecipeError
        Fewer than two runs, a run given twice, an argument of the wrong type: one line.
    cosim.errors.ResultsError
        A folder that is no run folder, or a file in it that is missing or changed since cosim
        wrote it (checked against the folder's manifest): one line.
    """
    from .compare import compare_runs
    from .errors import RecipeError

    if len(runs) == 1 and isinstance(runs[0], (list, tuple)):
        runs = tuple(runs[0])
    folders = []
    for i, run in enumerate(runs):
        folder = run.output if isinstance(run, Run) else _folder(run, f"runs[{i}]")
        if folder is None:
            raise RecipeError(f"runs[{i}]: expected a run folder but was None")
        folders.append(folder)
    return compare_runs(folders, _folder(output, "output"))


def export(run, format: str, output=None):
    """Export a run's trials, metrics and verdict for other tools (what ``cosim export`` does).

    Parameters
    ----------
    run : str, os.PathLike or Run
        The run folder.
    format : {"csv", "mat", "parquet"}
        CSV files (a header ``motor_angle [rad]``), one MATLAB ``.mat`` file (a struct with units
        as fields), or Parquet files with names and units in their Arrow field metadata; see
        :mod:`cosim.export`.
    output : str or os.PathLike, optional
        The folder to write into (default: ``<run>-<format>`` beside the run folder).

    Returns
    -------
    cosim.export.Exported
        ``output``, ``files`` (the paths written) and ``note`` (set for a run folder whose trial
        files carry no FMU names or units: exported with summary.json's names, without units).

    Raises
    ------
    cosim.errors.RecipeError
        An unknown format, an argument of the wrong type: one line.
    cosim.errors.ResultsError
        A file of the run folder that is missing or changed since cosim wrote it, or an output file
        that cosim did not write: one line.
    """
    from .export import export_run

    folder = run.output if isinstance(run, Run) else _folder(run, "run")
    _text(format, "format", optional=False)
    return export_run(folder, format, _folder(output, "output"))


def analyze(recipe, n_freq: int = 4096) -> dict:
    """Will the recipe's design converge?  The report of ``cosim analyze --json``, as data.

    Parameters
    ----------
    recipe : str, os.PathLike, dict or Recipe
        What :func:`load_recipe` accepts.
    n_freq : int, default 4096
        Frequencies on (0, pi] for the frequency-domain conditions.

    Returns
    -------
    dict
        ``recipe``, ``plant``, ``learner``, ``samples``, ``predicted_variance`` and ``channels``:
        per channel a list of entries (against the plant's impulse response from the FMU, and
        against the ``[model]`` when there is one), each with the spectral radius, the monotonic
        convergence bound and the asymptotic error (see :mod:`cosim.analysis`).
    """
    from .analysis import analyze_recipe

    n_freq = _whole(n_freq, "n_freq", 2, 2**24, optional=False)
    return analyze_recipe(load_recipe(recipe), n_freq=n_freq)


def open_plant(plant, *, fmi_version: int | None = None, inputs=None, measured=None, controlled=None,
               parameters=None, step: float | None = None, units=None, isolate: str = "auto",
               timeout: float | None = None, accept_step: bool = False, interface: str = "auto"):
    """Open an FMU plant to step trials on.

    Parameters
    ----------
    plant : str or os.PathLike
        A bundled plant's name (``"two_mass"``, built on first use) or a ``.fmu`` file.
    fmi_version : int, optional
        2 or 3: which build of a bundled plant (default 2).
    inputs, measured, controlled : sequence of str, optional
        The FMU variables of the ILC inputs, the measured outputs y and the controlled outputs z
        (a bundled plant's default: its ``[io]`` table).
    parameters : mapping, optional
        FMU parameters to set, by name.
    step : float, optional
        Communication step h in seconds (default the FMU's).
    units : mapping, optional
        Expected unit per variable, checked against the FMU's.
    isolate : {"auto", "always", "never"}
        Run the FMU in a child process ("auto": FMUs this project did not build).
    timeout : float, optional
        Wall-clock limit in seconds per trial of an isolated FMU.
    accept_step : bool, default False
        Accept a step the FMU's default experiment does not suggest.
    interface : {"auto", "co_simulation", "model_exchange"}
        Which interface of the FMU to run ("auto": co-simulation where the FMU offers it, else
        model exchange), as ``[plant] interface``.

    Returns
    -------
    cosim.plant.FmuPlant
        ``plant.run_trial(u)`` steps one trial: ``u`` of shape (N, n_inputs) in, a
        :class:`cosim.plant.Trial` (``time`` (N,), ``measured`` (N, n_measured), ``controlled``,
        ``outputs``) out.  Close it with ``plant.close()`` or use it in a ``with`` block.

    Raises
    ------
    cosim.errors.RecipeError
        An argument of the wrong type or range (checked before the FMU is opened): one line.
    cosim.errors.PlantError
        An FMU that cannot be opened or configured as asked: one line.
    """
    from .errors import RecipeError
    from .plant import open_plant as _open

    import os

    if isinstance(plant, bytes) or not isinstance(plant, (str, os.PathLike)):
        raise RecipeError(f"plant: expected a bundled plant's name or a .fmu path but was {_shown(plant)}")
    if fmi_version is not None and (isinstance(fmi_version, bool) or fmi_version not in (2, 3)):
        raise RecipeError(f"fmi_version: expected 2 or 3 but was {_shown(fmi_version)}")
    for name, value in (("inputs", inputs), ("measured", measured), ("controlled", controlled)):
        if value is not None and (isinstance(value, str) or not all(isinstance(v, str) for v in value)):
            raise RecipeError(f"{name}: expected a list of FMU variable names (strings) but was {_shown(value)}")
    for name, value in (("parameters", parameters), ("units", units)):
        if value is not None and (not hasattr(value, "items") or not all(isinstance(k, str) for k in value)):
            raise RecipeError(f"{name}: expected a mapping of FMU variable names (strings) but was {_shown(value)}")
    for name, value in (("step", step), ("timeout", timeout)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                  or not 0 < value < float("inf")):
            raise RecipeError(f"{name}: expected a finite number > 0 (seconds) but was {_shown(value)}")
    if isolate not in ("auto", "always", "never"):
        raise RecipeError(f"isolate: expected 'auto', 'always' or 'never' but was {_shown(isolate)}")
    _flag(accept_step, "accept_step", optional=False)
    if interface not in ("auto", "co_simulation", "model_exchange"):
        raise RecipeError(f"interface: expected 'auto', 'co_simulation' or 'model_exchange' but was {_shown(interface)}")
    return _open(plant, fmi_version=fmi_version, inputs=inputs, measured=measured, controlled=controlled,
                 parameters=parameters, step=step, units=units, isolate=isolate, timeout=timeout,
                 accept_step=accept_step, interface=interface)


class Session:
    """Manual iterations: a recipe's learner driving a machine trial by trial.

    ``Session(recipe, output)`` starts a run folder (``cosim step --init``) and ``Session(run_dir)``
    opens one; then, per trial, apply :meth:`next_input` to the machine and pass what it measured to
    :meth:`record`.  The folder is the one ``cosim step`` keeps (see :mod:`cosim.manual`).

    Parameters
    ----------
    recipe : str, os.PathLike, dict or Recipe
        With ``output``: the recipe to start from.  Alone: an existing run folder to go on with.
    output : str or os.PathLike, optional
        The new run folder (default ``[run] output``, else ``runs/<name>``).
    trials : int, optional
        Trials planned (default ``[run] trials``).
    rerun : bool, optional
        Override ``[log] rerun``.
    fresh : bool, optional
        Replace the simulated run ``output`` holds (refused otherwise, as by :func:`run`; without
        ``output`` a folder holding a run gives way to the next numbered one).

    Raises
    ------
    cosim.errors.RecipeError
        ``trials`` not a whole number >= 1, ``output`` not a path, ``rerun`` or ``fresh`` not a bool: one line,
        before anything is created.
    """

    def __init__(self, recipe, output=None, *, trials: int | None = None, rerun: bool | None = None,
                 fresh: bool = False):
        from . import manual

        trials = _whole(trials, "trials")
        _flag(rerun, "rerun")
        _flag(fresh, "fresh")
        output = _folder(output, "output")
        self.rerun = rerun
        if output is None and isinstance(recipe, (str, Path)) and Path(recipe).is_dir():
            self.output = Path(recipe)
        else:
            self.output = manual.init(load_recipe(recipe), output, trials=trials, rerun=rerun, kind="machine",
                                      fresh=fresh)

    def __repr__(self) -> str:
        return f"Session({str(self.output)!r}, next trial {self.trial})"

    def _next(self):
        import pyarrow as pa
        import pyarrow.parquet as pq

        from .errors import ResultsError
        from .folders import read_settled
        from .manual import NEXT_PARQUET

        try:
            data = read_settled(self.output, NEXT_PARQUET)
        except FileNotFoundError:
            raise ResultsError(f"{self.output}: no next input: the run is over ({Run(self.output).message})") from None
        return pq.read_table(pa.BufferReader(data)).to_pydict()

    @property
    def trial(self) -> int:
        """The number k of the next trial to run on the machine."""
        return int(Run(self.output).trials)

    @property
    def input_names(self) -> list:
        """The FMU variables the columns of :meth:`next_input` are for."""
        return [name for name in self._next() if name not in ("trial", "time")]

    @property
    def time(self):
        """The trial's time grid, shape (N,)."""
        import numpy as np

        return np.asarray(self._next()["time"])

    def next_input(self):
        """What to apply to the machine in the next trial, a column per name in :attr:`input_names`.

        Returns
        -------
        ndarray, shape (N, len(input_names))
            Column i for the FMU input ``input_names[i]``: ``r + u_k`` when the recipe's ILC signal
            enters at the reference, else ``u_k``.  For a system with ``ilc_enters = "connection"``
            the ILC columns hold ``u_k`` (added onto the connections they name) and a further column
            per system input holds the reference ``r`` it takes.
        """
        import numpy as np

        table = self._next()
        return np.column_stack([np.asarray(v, dtype=float) for k, v in table.items() if k not in ("trial", "time")])

    def record(self, measured) -> dict:
        """Append the trial the machine ran with :meth:`next_input` and compute the next input.

        Parameters
        ----------
        measured : mapping, pandas.DataFrame, str or os.PathLike
            The measured outputs y by FMU variable name, one value per sample, and the controlled
            outputs z where the machine measured them (else recorded as not measured): a dict of
            arrays, a DataFrame, or a CSV/Parquet file.

        Returns
        -------
        dict
            ``trial`` (k), ``status`` (``waiting``, ``completed``, ``converged``, ``diverged``),
            ``message``, ``metrics`` (trial k's row) and ``next_input`` (as :meth:`next_input`
            returns it, or None when the run is over).

        Raises
        ------
        cosim.errors.ResultsError
            A wrong length, a missing y channel, a value that is not finite, another trial's file:
            one line, and nothing is appended.
        """
        from . import manual

        return manual.step(self.output, measured, rerun=self.rerun)

    def run(self) -> Run:
        """The run folder as a :class:`Run` (metrics, trials, summary)."""
        return Run(self.output)
