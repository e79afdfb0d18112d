"""The Python API of cosim (re-exported by :mod:`cosim`): what the command line does, as functions.

Importing it is light (no pandas, SciPy's signal module, fmpy or rerun); each function imports what
it needs when called, and pandas only where a DataFrame is returned.
"""

from __future__ import annotations

import copy
from pathlib import Path

__all__ = ["load_recipe", "run", "sweep", "analyze", "open_plant", "Run", "Sweep", "Session"]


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
        One line naming the file (or ``<dict>``), the section and key, expected against found.
    """
    from .errors import RecipeError
    from .recipe import Recipe, load_recipe as _load, recipe_from_dict

    if isinstance(recipe, Recipe):
        return recipe
    if isinstance(recipe, dict):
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
        What ``cosim run`` exits with: 0, or 3 for a diverged run.
    """

    def __init__(self, output, status: str | None = None, message: str | None = None, exit_code: int = 0,
                 result=None):
        self.output = Path(output)
        summary = self.summary if status is None else None
        self.status = status if status is not None else summary.get("status")
        self.message = message if message is not None else summary.get("message")
        self.exit_code = exit_code
        self.result = result            # the cosim.loop.RunResult, when this process ran it

    def __repr__(self) -> str:
        return f"Run({str(self.output)!r}, status={self.status!r}, trials={self.trials})"

    @property
    def summary(self) -> dict:
        """``summary.json`` as a dict: the recipe, plant, learner, status and per-trial metrics."""
        import json

        from .folders import Folder

        folder = Folder.reopen(self.output, "run")
        try:
            return json.loads(folder.verified("summary.json"))    # checked against the manifest
        finally:
            folder.release()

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


def run(recipe, trials: int | None = None, output=None, *, quiet: bool = True, rerun: bool | None = None,
        spawn: bool = False, connect: str | None = None) -> Run:
    """Run a recipe's ILC trials and store them in a run folder.

    Parameters
    ----------
    recipe : str, os.PathLike, dict or Recipe
        What :func:`load_recipe` accepts.
    trials : int, optional
        Number of trials (default ``[run] trials``).
    output : str or os.PathLike, optional
        The run folder (default ``[run] output``, else ``runs/<name>``).
    quiet : bool, default True
        False: a progress line on stderr.
    rerun : bool, optional
        Override ``[log] rerun`` (False: no ``run.rrd``; the results are the same).
    spawn, connect
        Stream the recording to a new rerun viewer, or to the one at the gRPC URL ``connect``.

    Returns
    -------
    Run
        The run: ``status``, ``metrics`` (DataFrame), ``trial(k)``, ``summary``, ``output``.
        A diverged run is returned (``status == "diverged"``, ``exit_code == 3``), not raised.

    Raises
    ------
    cosim.errors.CosimError
        A bad recipe, a plant that fails, results that cannot be written: one line.
    """
    import dataclasses

    from .loop import run_recipe

    recipe = load_recipe(recipe)
    if rerun is not None:
        recipe = dataclasses.replace(recipe, log=dataclasses.replace(recipe.log, rerun=rerun))
    if recipe.log.rerun or spawn or connect:
        from . import recording

        recording.prestart()
    result = run_recipe(recipe, trials=trials, output=Path(output) if output is not None else None, quiet=quiet,
                        spawn=spawn, connect=connect)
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
    """

    def __init__(self, result):
        self.output, self.points, self.failures, self.table = result.output, result.points, result.failures, \
            result.table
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
    """
    from .sweep import check_scheduler_address, run_sweep

    if scheduler is not None:
        check_scheduler_address(scheduler)
    result = run_sweep(load_recipe(recipe), runs=runs, grid=grid, workers=workers, scheduler=scheduler,
                       output=Path(output) if output is not None else None, trials=trials, quiet=quiet, fresh=fresh)
    return Sweep(result)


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

    return analyze_recipe(load_recipe(recipe), n_freq=n_freq)


def open_plant(plant, *, fmi_version: int | None = None, inputs=None, measured=None, controlled=None,
               parameters=None, step: float | None = None, units=None, isolate: str = "auto",
               timeout: float | None = None, accept_step: bool = False):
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

    Returns
    -------
    cosim.plant.FmuPlant
        ``plant.run_trial(u)`` steps one trial: ``u`` of shape (N, n_inputs) in, a
        :class:`cosim.plant.Trial` (``time`` (N,), ``measured`` (N, n_measured), ``controlled``,
        ``outputs``) out.  Close it with ``plant.close()`` or use it in a ``with`` block.
    """
    from .plant import open_plant as _open

    return _open(plant, fmi_version=fmi_version, inputs=inputs, measured=measured, controlled=controlled,
                 parameters=parameters, step=step, units=units, isolate=isolate, timeout=timeout,
                 accept_step=accept_step)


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
    """

    def __init__(self, recipe, output=None, *, trials: int | None = None, rerun: bool | None = None):
        from . import manual

        self.rerun = rerun
        if output is None and isinstance(recipe, (str, Path)) and Path(recipe).is_dir():
            self.output = Path(recipe)
        else:
            self.output = manual.init(load_recipe(recipe), output, trials=trials, rerun=rerun, kind="machine")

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
            The measured and controlled outputs by FMU variable name, one value per sample (a dict
            of arrays, a DataFrame, or a CSV/Parquet file).

        Returns
        -------
        dict
            ``trial`` (k), ``status`` (``waiting``, ``completed``, ``converged``, ``diverged``),
            ``message``, ``metrics`` (trial k's row) and ``next_input`` (as :meth:`next_input`
            returns it, or None when the run is over).

        Raises
        ------
        cosim.errors.ResultsError
            A wrong length, a missing channel, a value that is not finite, another trial's file:
            one line, and nothing is appended.
        """
        from . import manual

        return manual.step(self.output, measured, rerun=self.rerun)

    def run(self) -> Run:
        """The run folder as a :class:`Run` (metrics, trials, summary)."""
        return Run(self.output)
