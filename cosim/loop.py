"""The ILC trial loop: u_k -> plant -> errors -> metrics -> log -> learner -> u_{k+1}.

Per trial k:

- the plant input is ``r + u_k`` (``ilc_enters = "reference"``) or ``u_k`` (``"input"``);
- the learning error is ``e_k = r - y_k`` on the measured outputs (or ``r - z_k`` when the recipe
  says ``learn_from = "controlled"``); the task is always judged on ``r - z_k``;
- metrics (see :func:`trial_metrics`) are computed, every result file is rewritten and the trial
  is logged before the learner computes ``u_{k+1}``;
- the run stops early, keeping what was done, when the learning error is not finite or its RMS
  exceeds ``divergence_factor`` times trial 0's, or when the controlled RMS reaches ``tolerance``
  (both judged on the trials of the learner's current input, when it also runs auxiliary
  experiments: see ``trial_role`` in cosim.learners).
"""

from __future__ import annotations

import math
import sys
import time as wallclock
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import budget, results
from .bounds import InputBounds
from .fmu.sandbox import policy_of, sandbox_of
from .errors import EXIT_DIVERGED, EXIT_NOT_CONVERGING, EXIT_USER, CosimError, PlantError, RecipeError, ResultsError
from .paths import names_fmu_file
from .learners import Problem, learner_class
from .plant import FmuPlant, open_plant
from .recipe import Recipe


def trial_metrics(e: np.ndarray, z_error: np.ndarray, first: dict | None) -> dict:
    """Per-trial numbers for the learning error ``e`` and the controlled error ``z_error`` (N, channels).

    ``rms`` = ||e||_2 / sqrt(N) over all channels, ``max`` = max |e|, ``mse`` = mean e^2, and
    Norrlöf & Gunnarsson's normalized measure (22): ``V2`` = max over channels of ||e_k,c||_2
    divided by the largest channel 2-norm of trial 0, ``Vinf`` the same with the max-norm.
    """
    out: dict = {}
    with np.errstate(over="ignore", invalid="ignore"):   # an overflowing error is reported, not warned about
        _metrics_into(out, e, z_error, first)
    return out


def _metrics_into(out: dict, e: np.ndarray, z_error: np.ndarray, first: dict | None) -> None:
    for prefix, err in (("e", e), ("z", z_error)):
        n = err.shape[0]
        peak = float(np.max(np.abs(err)))
        # scaled by the peak, so an error of 1e200 has an RMS of about 1e200, not inf
        scaled = err / peak if 0 < peak < np.inf else err
        scale = peak if 0 < peak < np.inf else 1.0
        norms2 = np.linalg.norm(scaled, axis=0) * scale
        norms_inf = np.max(np.abs(err), axis=0)
        out[f"{prefix}_rms"] = float(np.sqrt(np.mean(scaled**2)) * scale)
        out[f"{prefix}_max"] = peak
        out[f"{prefix}_mse"] = float(np.mean(err**2))
        base2 = first[f"_{prefix}_norm2"] if first else float(np.max(norms2))
        base_inf = first[f"_{prefix}_norminf"] if first else float(np.max(norms_inf))
        out[f"{prefix}_V2"] = float(np.max(norms2) / base2) if base2 > 0 else 0.0
        out[f"{prefix}_Vinf"] = float(np.max(norms_inf) / base_inf) if base_inf > 0 else 0.0
        for c in range(err.shape[1]):
            out[f"{prefix}_rms[{c}]"] = float(norms2[c] / math.sqrt(n))
        out[f"_{prefix}_norm2"] = base2
        out[f"_{prefix}_norminf"] = base_inf


def exit_code_of(status: str, verdict: str | None) -> int:
    """What ``cosim run`` (and ``cosim step``, at a run's end) exits with: 0 for a run that converged or
    is converging, 3 diverged, 5 every trial ran but the learning is not converging (cosim.verdict)."""
    if status == "completed" and verdict == "not converging":
        return EXIT_NOT_CONVERGING
    return {"completed": 0, "converged": 0, "diverged": EXIT_DIVERGED}.get(status, EXIT_USER)


@dataclass
class RunResult:
    """What a run did: ``status`` is completed, converged, diverged or failed; ``verdict`` whether its
    learning worked (a :class:`cosim.verdict.Verdict`, None for a run that did not end)."""

    status: str
    message: str
    output: Path | None
    metrics: list[dict] = field(default_factory=list)
    wall_time: float = 0.0
    evaluation: dict | None = None    # the [evaluate] trial's numbers (evaluate_transfer), when the recipe has one
    verdict: object = None

    @property
    def exit_code(self) -> int:
        return exit_code_of(self.status, self.verdict.verdict if self.verdict is not None else None)


def planned_iterations(learner, n_trials: int) -> int:
    """How many of trials 0 ... n_trials - 1 are iterations (of the learner's current input)."""
    role = getattr(learner, "trial_role", None)
    return n_trials if role is None else sum(1 for k in range(n_trials) if role(k) == "current")


class Progress:
    """``iteration j of 0..J-1 [####....] rms e …  z …`` on one line of stderr (redrawn in place on a
    terminal), counted from 0 as everything else is.  For a learner whose iterations run several
    experiments (model_free) the line names the experiment and shows its iteration's current-input
    RMS: a probe's error is no result."""

    def __init__(self, total: int, enabled: bool, iterations: int | None = None, role=None):
        self.total, self.enabled, self.role = total, enabled, role
        self.iterations = total if iterations is None else iterations
        self.tty = sys.stderr.isatty()
        self._current: tuple[float, float] | None = None

    def update(self, k: int, e_rms: float, z_rms: float, row: dict | None = None) -> None:
        if not self.enabled:
            return
        row = row or {}
        j = int(row.get("iteration", k))
        probe = "is_current_input" in row and not row["is_current_input"]
        if not probe or self._current is None:
            self._current = (e_rms, z_rms)
        width = 24
        filled = int(width * (k + 1) / self.total)
        last = self.iterations - 1
        role = f" ({self.role(k) if self.role else 'probe'} experiment, trial {k})" if probe else ""
        e_shown, z_shown = self._current
        line = (f"iteration {j:>{len(str(last))}} of 0..{last} [{'#' * filled}{'.' * (width - filled)}] "
                f"rms e {e_shown:.3e}  z {z_shown:.3e}{role}")
        sys.stderr.write(("\r" + line) if self.tty else line + "\n")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")


def _samples(recipe: Recipe, plant: FmuPlant) -> int:
    """N, from ``samples`` or from ``duration`` at the plant's step, checked before anything is allocated."""
    spec, step = recipe.reference, plant.step
    if not (math.isfinite(step) and step > 0):
        raise RecipeError(f"{recipe.path}: [plant] step: expected a finite communication step > 0 but the plant's "
                          f"step is {step}")
    if spec.samples is not None:
        n = spec.samples
    else:
        ratio = spec.duration / step
        if not ratio <= budget.MAX_SAMPLES:      # also inf and nan, e.g. duration 1e300 at step 1e-300
            raise RecipeError(f"{recipe.path}: [reference] duration: {spec.duration:g} s at the step h = {step:g} s "
                              f"gives {ratio:.4g} samples: expected at most {budget.MAX_SAMPLES:.0e} (shorten the "
                              "duration or lengthen [plant] step)")
        n = int(round(ratio)) + 1
        if n < 2:
            raise RecipeError(f"{recipe.path}: [reference] duration: {spec.duration:g} s at the step h = {step:g} s "
                              f"gives {n} sample: expected at least 2 (a duration of at least one step)")
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):   # never a silently shorter or longer trial
            below, above = max(1, math.floor(ratio)) * step, (max(1, math.floor(ratio)) + 1) * step
            raise RecipeError(f"{recipe.path}: [reference] duration: {spec.duration:g} s is not a whole number of "
                              f"steps h = {step:g} s ({ratio:.6g} steps): expected a multiple of the step, such as "
                              f"{below:.10g} s or {above:.10g} s")
    budget.check_samples(n, f"{recipe.path}: [reference] samples")
    if not math.isfinite(plant.start_time + (n - 1) * step):
        raise RecipeError(f"{recipe.path}: [plant] step: {n} samples of {step:g} s end past the largest time a "
                          "double holds")
    return n


def _check_budget(recipe: Recipe, plant: FmuPlant, n: int, trials: int | None, output: Path | None) -> None:
    """Refuse up front a run whose arrays or files cannot fit (cosim.budget has the estimates)."""
    channels = max(len(plant.input_names), len(plant.measured_names), len(plant.controlled_names))
    recorded = len(getattr(plant, "recorded_names", ()))
    trials = trials if trials is not None else recipe.run.trials
    where = f"{recipe.path}: [reference]/[run] trials"
    if output is not None:   # first: a run of too many trials is above all one that fills the disk
        logged = len(recipe.log.signals) if recipe.log.rerun else 0
        budget.check_disk(budget.run_disk(n, channels, recorded, trials, logged), output,
                          f"{where}: {trials} trial(s) of {n} samples x {channels} channel(s)")
    budget.check_memory(budget.trial_memory(n, channels, recorded) + trials * budget.METRICS_BYTES_PER_TRIAL,
                        f"a trial of {n} samples x {channels} channel(s) (+ {recorded} recorded outputs) over "
                        f"{trials} trial(s)", where)


def _reference(recipe: Recipe, plant: FmuPlant, trials: int | None = None,
               output: Path | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, the reference r of the learning channels and the desired controlled outputs z_d.

    z_d is r itself, unless the generator says otherwise through a ``controlled(t, base)`` method
    (a robot program's joint references r against its tool path z_d)."""
    spec = recipe.reference
    n = _samples(recipe, plant)
    _check_budget(recipe, plant, n, trials, output)
    t = plant.time_vector(n, 0.0)
    r_columns, z_columns = [], []
    for i, generator in enumerate(spec.channels):
        try:
            r = np.asarray(generator(t, recipe.base), dtype=float)
            z = np.asarray(generator.controlled(t, recipe.base), dtype=float) if hasattr(generator, "controlled") \
                else r
        except RecipeError as exc:
            raise RecipeError(f"{recipe.path}: [reference] channel {i}: {exc}") from None
        for name, values in (("r", r), ("z_d", z)):
            # the generic safety net: whatever a generator's keys did, a reference is finite or refused
            if values.shape[:1] != (n,) or values.ndim > 2:
                raise RecipeError(f"{recipe.path}: [reference] channel {i} ({_kind(generator)}): expected {n} "
                                  f"samples but the generator gave shape {values.shape}")
            bad = np.nonzero(~np.isfinite(values.reshape(n, -1)).all(axis=1))[0]
            if len(bad):
                raise RecipeError(f"{recipe.path}: [reference] channel {i} ({_kind(generator)}): {name} is not "
                                  f"finite from t = {t[bad[0]]:.6g} s (sample {bad[0]}): expected finite values; "
                                  "check the generator's keys")
        # a generator gives one channel (N,) or several at once (N, c), e.g. joint angles of a path
        r_columns.append(r[:, None] if r.ndim == 1 else r)
        z_columns.append(z[:, None] if z.ndim == 1 else z)
    return t, np.hstack(r_columns), np.hstack(z_columns)


def _kind(generator) -> str:
    from .references import REFERENCES

    return next((k for k, cls in REFERENCES.items() if isinstance(generator, cls)), type(generator).__name__)


def open_recipe_plant(recipe: Recipe) -> FmuPlant:
    """The recipe's plant, opened; ``plant.reads`` holds the input files opening it read
    (cosim.reader: the FMU, a system's files), which a run's provenance names."""
    from . import reader

    with reader.recording() as ledger:
        plant = _open_recipe_plant(recipe)
    plant.reads = ledger
    return plant


def _open_recipe_plant(recipe: Recipe) -> FmuPlant:
    spec = recipe.plant
    if spec.system is not None:   # a system of FMUs (cosim.fmu.system)
        from .fmu.system import open_recipe_system

        return open_recipe_system(recipe)
    fmu = spec.fmu
    if names_fmu_file(fmu) and not Path(fmu).is_absolute():
        fmu = str(recipe.base / fmu)
    try:
        return open_plant(fmu, fmi_version=spec.fmi_version, inputs=spec.ilc_input, measured=spec.measured,
                          controlled=spec.controlled, parameters=spec.parameters, step=spec.step, units=spec.units,
                          isolate=spec.isolate, timeout=spec.timeout, accept_step=spec.accept_step,
                          sandbox=policy_of(recipe), interface=spec.interface)
    except CosimError as exc:
        raise type(exc)(f"{recipe.path}: [plant] {exc}") from None


@dataclass
class Prepared:
    """A recipe made concrete: the open plant, the signals of the task, and the learner."""

    plant: FmuPlant
    time: np.ndarray
    reference: np.ndarray
    z_desired: np.ndarray
    problem: Problem
    learner: object
    #: every input file the plant, the reference, the model and the learner were made of (cosim.reader)
    reads: object = None


def prepare(recipe: Recipe, plant: FmuPlant | None = None, *, trials: int | None = None,
            output: Path | None = None) -> Prepared:
    """Open the recipe's plant, generate its reference, build the nominal model and the learner.

    The caller closes ``prepared.plant``.  An already open ``plant`` (of this recipe's ``[plant]``)
    is used as it is — a sweep reuses one per worker instead of extracting the FMU for every run.
    ``trials`` (default ``[run] trials``) and ``output`` (the run folder, None: nothing is written)
    size the memory and disk budget checks (cosim.budget), made before the first big allocation."""
    from . import reader

    with reader.recording() as ledger:
        return _prepare(recipe, plant, trials, output, ledger)


def _prepare(recipe: Recipe, plant: FmuPlant | None, trials: int | None, output: Path | None, ledger) -> Prepared:
    owned = plant is None
    plant = open_recipe_plant(recipe) if owned else plant
    ledger.merge(getattr(plant, "reads", None))     # a plant opened before (a sweep's) read its files then
    try:
        t, r, z_desired = _reference(recipe, plant, trials, output)
        channels = r.shape[1]
        counts = {"reference channels": channels, "ILC inputs": len(plant.input_names),
                  "measured outputs": len(plant.measured_names)}
        if recipe.plant.learn_from == "controlled":
            counts["controlled outputs"] = len(plant.controlled_names)
        if len(set(counts.values())) != 1:
            raise RecipeError(f"{recipe.path}: [plant]/[reference]: per-channel ILC needs as many reference "
                              "channels, ILC inputs and learned outputs, but found "
                              + ", ".join(f"{v} {k}" for k, v in counts.items()))
        if z_desired.shape[1] != len(plant.controlled_names):
            raise RecipeError(f"{recipe.path}: [plant]/[reference]: the reference gives {z_desired.shape[1]} "
                              f"desired controlled output(s) but the plant has {len(plant.controlled_names)} "
                              f"controlled output(s) ({', '.join(plant.controlled_names)})")
        _check_filters(recipe, plant.step)
        _check_evaluate(recipe, plant.step, plant)
        feed = getattr(plant, "use_reference", None)   # a system whose ILC signal enters on a connection
        if feed is not None:   # identification experiments hold the start, as operating_input does
            feed(np.repeat(r[:1], len(r), axis=0))
        model = None
        from .fmu_model import FmuSpec

        if recipe.model is not None and any(isinstance(spec, FmuSpec) for spec in recipe.model.channels):
            from .fmu_model import open_fmu_model

            model = open_fmu_model(recipe.model.channels[0], recipe, plant, r)
        elif recipe.model is not None:
            from .models import build_nominal_model

            try:
                model = build_nominal_model(list(recipe.model.channels), plant.step, channels, plant=plant,
                                            base_input=operating_input(recipe, r))
            except RecipeError as exc:
                raise RecipeError(f"{recipe.path}: {exc}") from None
            except CosimError as exc:   # the plant failed during an identification experiment
                raise type(exc)(f"{recipe.path}: [model] identifying the model on the plant: {exc}") from None
        if feed is not None:
            feed(r)
        problem = Problem(reference=r, time=t, step=plant.step, ilc_enters=recipe.plant.ilc_enters, model=model)
        try:
            learner = learner_class(recipe.learner.kind)(problem, recipe.learner.params)
        except RecipeError as exc:
            raise RecipeError(f"{recipe.path}: {exc}") from None
    except BaseException:
        close_model = getattr(locals().get("model"), "close", None)
        if close_model is not None:
            close_model()
        if owned:
            plant.close()
        raise
    return Prepared(plant=plant, time=t, reference=r, z_desired=z_desired, problem=problem, learner=learner,
                    reads=ledger)


def _check_filters(recipe: Recipe, step: float) -> None:
    """The recipe's Butterworth filters, designed once up front: a Q whose cut-off and order give an
    unstable or ill-conditioned filter (q_cutoff = 1e-12 at q_order = 12), or a disturbance shape at or
    past the Nyquist frequency, is refused naming its keys before the first trial (and in cosim analyze)."""
    from .filters import checked_butterworth

    params = recipe.learner.params
    cutoff, order = getattr(params, "q_cutoff", None), getattr(params, "q_order", None)
    if cutoff is not None and order is not None:
        try:
            checked_butterworth(order, cutoff, "low")
        except ValueError as exc:
            raise RecipeError(f"{recipe.path}: [learner] ({recipe.learner.kind}) q_cutoff = {cutoff:g}, q_order = "
                              f"{order}: {exc}") from None
    for which in ("load", "measurement", "repeating"):
        spec = getattr(recipe.disturbance, which, None)
        if spec is None or spec.filter == "none" or spec.variance == 0:
            continue
        nyquist = 0.5 / step
        where = f"{recipe.path}: [disturbance] {which}"
        if not spec.cutoff_hz < nyquist:
            raise RecipeError(f"{where} cutoff_hz: expected a cut-off below the Nyquist frequency {nyquist:g} Hz "
                              f"(step {step:g} s) but was {spec.cutoff_hz:g}")
        try:
            checked_butterworth(spec.order, spec.cutoff_hz / nyquist, spec.filter[:-4])
        except ValueError as exc:
            raise RecipeError(f"{where} cutoff_hz = {spec.cutoff_hz:g} Hz, order = {spec.order}: {exc}") from None


def operating_input(recipe: Recipe, r: np.ndarray) -> np.ndarray:
    """The plant input around which a model is identified: r(0) when the ILC signal is added to the
    reference (the machine holds its start), zero when u_k is the plant input itself."""
    return r[0] if recipe.plant.ilc_enters == "reference" else np.zeros(r.shape[1])


def run_provenance(recipe: Recipe, prepared: Prepared) -> dict:
    """What determines a run's trials: the recipe as it runs (less its name, output folder, trial
    count and logging, which change no trial's numbers), the SHA-256 of every input file its plant,
    reference, model and learner were made of (``prepared.reads``, cosim.reader: the FMU, a
    system's files, a CSV reference ...), and cosim itself (see cosim.folders)."""
    import copy

    from .folders import cosim_identity

    raw = copy.deepcopy(recipe.raw)
    for key in ("name", "output", "trials"):
        raw.get("run", {}).pop(key, None)
    raw.pop("log", None)
    raw.pop("sweep", None)
    return {"recipe": raw, "inputs": input_digests(prepared.reads, recipe.base), "cosim": cosim_identity()}


def input_digests(ledger, base: Path) -> dict[str, str]:
    """{name: SHA-256} of a ledger's files, as a provenance names them (cosim.reader.Ledger.names)."""
    return {name: entry.sha256 for name, entry in sorted(ledger.names(base).items())}


def input_listing(recipe: Recipe, prepared: Prepared) -> list[dict]:
    """The manifest's ``inputs``: every file this command read for the run, the recipe's own included."""
    from .reader import Ledger

    return Ledger().merge(recipe.reads).merge(prepared.reads).listing(recipe.base)


def note_inputs(folder, listing: list[dict]) -> None:
    """Add ``listing`` to the folder manifest's ``inputs`` (saved with it next): every file read for
    the folder by any command that wrote into it, by path (a resume's reads join the first run's)."""
    known = {entry["path"]: entry for entry in folder.manifest.get("inputs", [])}
    known.update({entry["path"]: entry for entry in listing})
    folder.manifest["inputs"] = list(known.values())


PROVENANCE_LABELS = {"recipe.": "", "inputs.": "the SHA-256 of the ",
                     "cosim.version": "the cosim version", "cosim.source": "cosim's source code (digest)"}


def check_simulated(folder) -> None:
    """ResultsError unless the run folder's trials were simulated: a machine's run is never continued
    on the FMU (its trials would be a mix of measured and simulated ones)."""
    from .folders import MEASURED_KINDS

    if folder.run_kind == "opcua":
        return      # a [machine] run (cosim.machine): continued on its machine by cosim run --resume (the
        #             recipe's fingerprint, [machine] and server included, is checked as for any resume)
    if folder.run_kind in MEASURED_KINDS:
        raise ResultsError(f"{folder.path}: holds trials measured on a machine (cosim step): continue it with "
                           f"cosim step {folder.path} --measured FILE; cosim run --resume continues simulated runs "
                           "only, never a machine's on the FMU")


def recipe_of_run(folder) -> tuple[Recipe, int]:
    """The recipe a run folder's manifest recorded (as it ran, not as its file may read now) and the
    number of trials it planned."""
    from .recipe import recipe_from_dict

    run = folder.manifest.get("run") or {}
    try:
        raw, path, planned = run["recipe"], run["recipe_path"], int(run["trials_planned"])
    except (KeyError, TypeError, ValueError):
        raise ResultsError(f"{folder.path}: its manifest does not record the recipe it ran; start it afresh "
                           "with cosim run RECIPE --fresh --output " + str(folder.path)) from None
    return recipe_from_dict(raw, Path(path)), planned


def run_recipe(recipe: Recipe, *, trials: int | None = None, output: Path | None = None, quiet: bool = True,
               spawn: bool = False, connect: str | None = None, run_index: int = 0, store: bool = True,
               on_trial=None, plant: FmuPlant | None = None, resume: bool = False, folder=None,
               fresh: bool = False) -> RunResult:
    """Run a recipe's trials.

    Parameters
    ----------
    trials, output
        Override ``[run] trials`` and ``[run] output``.
    spawn, connect
        Stream to a rerun viewer instead of writing ``run.rrd``.
    run_index
        Which Monte-Carlo run this is: it seeds the disturbances (with ``[run] seed``).
    store
        False: write nothing (no folder, no recording) — what a sweep's many runs want.
    on_trial
        Called as ``on_trial(k, signals)`` after every trial, ``signals`` the dict of (N, c) arrays
        (r, u, y, z, e, z_d, e_z, and the disturbances d, n when the recipe has them).
    plant
        An open plant of this recipe to use (and leave open) instead of opening one.
    resume
        Continue the run in ``output`` from its last completed trial: the learner is replayed on the
        trials on disk (no plant steps), then the loop goes on — the same result as a run that was
        never interrupted, since plants and disturbances are deterministic.  Only when the folder's
        manifest records the same provenance (recipe, FMU bytes, named files, cosim) and every trial
        file matches its checksum; otherwise ResultsError says what differs.
    folder
        The run's :class:`cosim.folders.Folder`, already held (``cosim run --resume`` reads the
        recipe from it first); released when the run ends.
    fresh
        Replace the run in the explicit ``output`` folder.  Without it such a folder holding a run is
        refused; with no ``output`` a run never replaces one: it takes the next numbered folder
        (:func:`cosim.folders.claim_run`), which ``RunResult.output`` names.

    A CosimError or KeyboardInterrupt that ends a stored run carries ``trials_done`` (the trials that
    landed on disk) and ``run_dir``.
    """
    from .folders import Folder, check_output_path, claim_run

    started = wallclock.perf_counter()
    n_trials = trials if trials is not None else recipe.run.trials
    if n_trials < 1:
        raise RecipeError(f"--trials: expected a whole number >= 1 but was {n_trials}")
    run_dir = folder.path if folder is not None else \
        check_output_path(output or recipe.run.output or Path("runs") / recipe.run.name, "output folder")
    sink, state = None, None
    try:
        prepared = prepare(recipe, plant, trials=n_trials, output=run_dir if store else None)
        try:
            if recipe.machine is not None:   # the trials run on a controller (cosim.machine)
                prepared = _on_machine(recipe, prepared, store and plant is None)
            if recipe.disturbance is not None and prepared.plant.measured_names and \
                    len(prepared.plant.measured_names) != len(prepared.plant.controlled_names):
                raise RecipeError(f"{recipe.path}: [disturbance]: the plant has {len(prepared.plant.measured_names)} "
                                  f"measured but {len(prepared.plant.controlled_names)} controlled outputs: expected "
                                  "the same number, since d_k acts on both")
            if store:
                provenance = run_provenance(recipe, prepared)
                if recipe.machine is not None:   # a resume against another server is refused
                    provenance["machine"] = prepared.plant.machine.identity()
                if resume:
                    folder = folder or Folder.reopen(run_dir, "run")
                    check_simulated(folder)
                    folder.check_provenance(provenance, "start it afresh with cosim run RECIPE --fresh "
                                            f"--output {run_dir}", PROVENANCE_LABELS)
                    state = _replay(recipe, prepared, folder, n_trials)
                    folder.remove_unlisted()
                else:
                    folder = claim_run(run_dir, provenance, numbered_runs=output is None, fresh=fresh,
                                       run_kind="simulated" if recipe.machine is None else "opcua")
                    run_dir = folder.path
                machine = getattr(prepared.plant, "machine", None)     # its security files (cosim.machine)
                note_inputs(folder, input_listing(recipe, prepared)
                            + (machine.reads.listing(recipe.base) if machine is not None else []))
                z_measured = bool(getattr(prepared.plant, "z_measured", True))
                sink = _FileSink(recipe, prepared, folder, n_trials, spawn, connect, keep=state.k if state else 0,
                                 kept_rows=state.metrics if state else None, z_measured=z_measured, z_base=z_measured,
                                 flagged=not z_measured, measured_source=None if machine is None else "machine")
                if state is not None:
                    sink.relog(state)
            progress = Progress(n_trials, enabled=not quiet, role=getattr(prepared.learner, "trial_role", None),
                                iterations=planned_iterations(prepared.learner, n_trials))
            result = _trials(recipe, prepared, n_trials, run_index, sink, progress, on_trial, started, state)
        finally:
            close_model = getattr(prepared.problem.model, "close", None)   # an FMU model (cosim.fmu_model)
            if close_model is not None:
                close_model()
            if plant is None:
                prepared.plant.close()
    except (CosimError, KeyboardInterrupt) as exc:
        if store:
            exc.run_dir = run_dir
            exc.trials_done = sink.landed if sink is not None else (state.k if state is not None else 0)
        raise
    finally:
        if folder is not None:
            folder.release()
    result.output = run_dir if store else None
    return result


def _on_machine(recipe: Recipe, prepared: Prepared, stored: bool) -> Prepared:
    """``prepared`` with the recipe's machine as its plant (connected and checked: cosim.machine.plant)."""
    if not stored:
        raise RecipeError(f"{recipe.path}: [machine]: a sweep (or a run that stores nothing) steps the FMU, never "
                          "the machine: expected cosim run for a [machine] recipe")
    if recipe.disturbance is not None:
        import warnings

        warnings.warn(f"cosim: {recipe.path}: [disturbance] is not added to the machine's trials: its measurements "
                      "hold its own disturbances and noise (cosim machine serve adds the recipe's)", stacklevel=3)
    from .machine.plant import attach

    return attach(recipe, prepared, len(prepared.time))


class _Writer:
    """Lands a run's files from a thread of its own, in order, so that the loop never waits for a disk:
    each trial file is written, fsync'ed, renamed and then entered in the manifest; metrics.parquet
    and summary.json, which count only landed trials, follow every half second and at the end,
    summary.json last.  A write that fails (a full disk) stops the writing; the loop learns of it at
    its next trial and ends the run with that one error."""

    def __init__(self, folder, summary: dict, title: str, plot: bool, keep_rows: list[dict]):
        import queue
        import threading

        self.folder, self.summary, self.title, self.plot = folder, summary, title, plot
        self.error_unit = None      # errors.png's (factor, unit label) of e and of z_d - z
        self.rows = list(keep_rows)          # the metrics of the trials landed so far
        self.error: CosimError | None = None
        self._queue = queue.Queue(maxsize=4)
        self._written = self._saved = -1.0
        self._thread = threading.Thread(target=self._work, name="cosim-writer", daemon=True)
        self._thread.start()
        from . import watchdog

        watchdog.at_hard_exit(self._list_landed)   # an FMU stuck in native code ends the process from there

    @property
    def landed(self) -> int:
        return len(self.rows)

    def trial(self, k: int, data: bytes, row: dict) -> None:
        if self.error is not None:
            raise self.error
        self._queue.put(("trial", k, data, row))

    def report(self, status: str, message: str, wall: float) -> None:
        self._queue.put(("report", status, message, wall))

    def flush(self) -> None:
        """Wait until every trial given so far is on disk and listed, with its checksum, in the saved
        manifest (a machine's trial lands before its next input is computed)."""
        import threading

        done = threading.Event()
        self._queue.put(("flush", done))
        done.wait()
        if self.error is not None:
            raise self.error

    def close(self, status: str, message: str, wall: float, verdict=None) -> None:
        from . import watchdog

        watchdog.forget_hard_exit(self._list_landed)
        self._queue.put(("final", status, message, wall, verdict))
        self._thread.join()

    def _list_landed(self) -> None:
        """Save the manifest now (it lags by up to half a second), so that every trial file that landed
        before the watchdog's ``os._exit`` is listed and kept by ``--resume``.  Called from the watchdog
        thread while the main thread is stuck inside the FMU and this writer waits on its queue."""
        self.folder.save()

    def _work(self) -> None:
        kind = None
        while kind != "final":
            kind, *item = self._queue.get()
            try:
                if kind == "trial" and self.error is None:
                    k, data, row = item
                    # The trial file is fsync'ed before the manifest lists it.  The manifest is saved at
                    # most every half second and synced at the end: one that lags (after a kill or a
                    # power cut) lists fewer trials than landed, never more, and the unlisted ones are
                    # run again on resume.
                    self.folder.write(results.trial_file(k), data, save=False)
                    self.rows.append(row)
                    if wallclock.perf_counter() - self._saved >= 0.5:
                        self._saved = wallclock.perf_counter()
                        self.folder.save(sync=False)
                elif kind == "flush":
                    try:
                        if self.error is None:
                            self.folder.save()
                    finally:
                        item[0].set()
                elif kind == "report" and self.error is None:
                    if wallclock.perf_counter() - self._written >= 0.5:
                        self._summary(*item)
                elif kind == "final":
                    self._final(*item)
            except CosimError as exc:
                self.error = self.error or exc
            except Exception as exc:  # noqa: BLE001 - reported by the loop, never lost in this thread
                self.error = self.error or CosimError(f"{self.folder.path}: writing the results failed: "
                                                      f"{type(exc).__name__}: {exc}")

    def _summary(self, status: str, message: str, wall: float, verdict=None) -> None:
        self._written = wallclock.perf_counter()
        if self.rows:
            self.folder.write("metrics.parquet", results.encode_metrics(self.rows), checksum=False, save=False)
        summary = {**self.summary, "status": status, "message": message, "trials_done": len(self.rows),
                   "wall_time_s": wall, **_verdict_fields(verdict), "metrics": self.rows}
        self.folder.write("summary.json", results.encode_summary(summary))   # read back by cosim step and the API

    def _final(self, status: str, message: str, wall: float, verdict=None) -> None:
        if self.error is not None:
            status, message, verdict = "failed", str(self.error), None
        try:
            # a run stopped early (Ctrl-C, SIGTERM, a failed or hung FMU) must end within 2 s: no plot
            # (matplotlib takes 0.5-2 s, more on a loaded machine); the resumed run draws it
            if self.plot and self.rows and status not in ("interrupted", "failed"):
                said = verdict.verdict if verdict is not None else status
                self.folder.write("errors.png", results.plot_png(self.rows, f"{self.title}: {said}",
                                                                 unit=self.error_unit),
                                  checksum=False, save=False, sync=False)
            self._summary(status, message, wall, verdict)
        finally:
            self.folder.manifest["status"] = status
            self.folder.manifest["run"]["trials_done"] = len(self.rows)
            self.folder.save()


class _FileSink:
    """Everything a run leaves on disk: trials, metrics, summary, plot and the rerun recording.

    A measured trial without z (``z_measured`` false: a measured file of cosim step that has no z, a
    machine that serves no controlled output) is recorded as not measured: null z columns in the trial
    file, None z metrics and ``z_measured`` (:func:`cosim.results.judged_row`; ``z_base``: trial 0 had
    z, ``flagged``: some trial of the run lacks it), a gap in the recording.  ``measured_source`` (a
    [machine] run) enters each trial in the manifest's ``measured`` table, from the writer's thread."""

    def __init__(self, recipe: Recipe, prepared: Prepared, folder, n_trials: int, spawn: bool,
                 connect: str | None, keep: int = 0, kept_rows: list[dict] | None = None, *,
                 z_measured: bool = True, z_base: bool = True, flagged: bool = False,
                 measured_source: str | None = None):
        self.recipe, self.folder, self.run_dir = recipe, folder, folder.path
        self.z_measured, self.z_base, self.flagged = z_measured, z_base, flagged
        self.measured_source = measured_source
        if measured_source is not None:
            folder.manifest.setdefault("measured", {})
        plant, t = prepared.plant, prepared.time
        self.logger = None
        self._rrd = None
        self._components = None        # a system's component outputs, in the order its recording takes them
        # each trial file names its columns' FMU variables and units in its Arrow metadata
        self.columns = results.ColumnNames.from_plant(plant, recipe.plant.learn_from)
        if recipe.log.rerun or spawn or connect:
            from .log import PlantNames
            from .log_views import component_outputs, describe_system
            from .recording import RecordingProcess

            # written through a descriptor made here, never followed through a link; listed, so a fresh
            # run replaces it
            self._rrd = None if (spawn or connect) else self.run_dir / "run.rrd"
            fd = None if self._rrd is None else folder.open_for_child("run.rrd")
            # the recording names channels and units as the FMU does
            names = PlantNames.from_plant(plant, recipe.plant.learn_from, recipe.log.path3d or None,
                                          learner=recipe.learner.params, ilc_enters=recipe.plant.ilc_enters)
            # a system of FMUs is drawn as one: its components, connections and each one's outputs
            system = describe_system(plant, prepared.reads)
            self._components = component_outputs(system) if system else None
            # written by a process of its own (cosim.recording): rerun's import and encoding stay off the run
            self.logger = RecordingProcess(recipe.run.name, fd=fd, spawn=spawn, connect=connect,
                                           signals=recipe.log.signals, trials=n_trials,
                                           iterations=planned_iterations(prepared.learner, n_trials),
                                           error_map=recipe.log.error_map, names=names, system=system)
            self.logger.log_reference_signal(t, prepared.reference, prepared.z_desired)
        summary = {
            "recipe": {"path": str(recipe.path), "contents": recipe.raw},
            "plant": {"fmu": str(plant.path), "label": plant.label, "fmi_version": plant.fmi_version,
                      "interface": getattr(plant, "interface", None),   # a system's components have their own
                      "step": plant.step, "inputs": plant.input_names, "measured": plant.measured_names,
                      "controlled": plant.controlled_names, "parameters": plant.parameters,
                      "ilc_enters": recipe.plant.ilc_enters, "learn_from": recipe.plant.learn_from,
                      "units": getattr(plant, "units", {}), "sandbox": sandbox_of(plant)},
            "learner": {"kind": recipe.learner.kind, "params": _params_dict(recipe.learner.params)},
            "samples": len(t), "trials_planned": n_trials,
            "provenance": {"fingerprint": folder.manifest["fingerprint"], "manifest": "cosim-manifest.json"},
        }
        folder.manifest["run"] = {"recipe": recipe.raw, "recipe_path": str(recipe.path), "trials_planned": n_trials,
                                  "samples": len(t), "trials_done": keep}
        folder.save()
        self.writer = _Writer(folder, summary, recipe.run.name, recipe.log.plot, kept_rows or [])
        from .log import PlantNames

        # errors.png in the unit of the recording's panels
        self.writer.error_unit = PlantNames.from_plant(plant, recipe.plant.learn_from).error_units(
            prepared.reference, prepared.reference if prepared.z_desired is None else prepared.z_desired)

    @property
    def landed(self) -> int:
        return self.writer.landed

    def relog(self, state: _State) -> None:
        """A resumed run's recording starts with the trials done before the interruption."""
        if self.logger is None:
            return
        for k, stored in enumerate(state.signals):
            self._log(k, stored["time"], self._with_components(stored, stored.get("outputs")),
                      results.logged_row(state.metrics[k]), stored["e"])

    def _with_components(self, signals: dict, outputs: dict | None) -> dict:
        """The signals a system's recording gets: with every component output, a column each."""
        if not self._components or not outputs or any(n not in outputs for n in self._components):
            return signals
        return {**signals, "component_outputs": np.column_stack([outputs[n] for n in self._components])}

    def _log(self, k: int, *args) -> None:
        """Trial k to the recording.  A recording that fails is a lost view, not lost results: one
        warning, and the run goes on without it."""
        try:
            self.logger.log_trial(k, *args)
        except RuntimeError as exc:
            self._drop_logger(f"at trial {k}", exc)

    def _drop_logger(self, when: str, exc: RuntimeError) -> None:
        import warnings

        logger, self.logger = self.logger, None
        logger.abandon()
        why = getattr(exc, "reason", None) or str(exc)
        flushed = getattr(logger, "flushed", None)
        if self._rrd is None:
            kept = "the viewer keeps what it received"
        elif flushed is None:
            kept = f"{self._rrd} keeps what it flushed before"
        elif flushed == 0:
            kept = f"{self._rrd} holds no trial (none was flushed before)"
        else:
            kept = f"{self._rrd} keeps the {flushed} trial{'' if flushed == 1 else 's'} it flushed before"
        goes_on = "its results" if when == "while closing" else "the run goes on, its results"
        warnings.warn(f"cosim: the rerun recording stopped {when}: {why}; {kept}; {goes_on} are the trial files",
                      stacklevel=2)

    def _log_verdict(self, verdict) -> None:
        """The run's verdict to the recording (its text document ``verdict``), after the last trial."""
        try:
            self.logger.log_verdict(verdict.verdict, verdict.message, verdict.basis())
        except RuntimeError as exc:
            self._drop_logger("at the verdict", exc)

    def trial(self, k: int, t: np.ndarray, signals: dict, metrics: list[dict], outputs: dict | None = None) -> None:
        from . import watchdog

        row = results.judged_row(metrics[-1], self.z_measured, self.z_base, self.flagged)
        data = results.encode_trial(k, t, signals, outputs, names=self.columns)
        if not self.z_measured:
            data = results.null_z(data)
        if self.measured_source is not None:
            # the writer's thread saves the manifest: idle (all landed) before it is touched here
            self.writer.flush()
        with watchdog.deferred():       # a Ctrl-C here lands after both: the trial is on disk and recorded, or neither
            if self.measured_source is not None:
                self.folder.manifest["measured"][str(k)] = {"source": self.measured_source} | (
                    {} if self.z_measured else {"z_measured": False})
            self.writer.trial(k, data, row)
            if self.logger is not None:
                self._log(k, t, self._with_components(signals, outputs), results.logged_row(row), signals["e"])

    def finish(self, metrics: list[dict], status: str, message: str, started: float, final: bool,
               verdict=None) -> None:
        wall = wallclock.perf_counter() - started
        if not final:
            self.writer.report(status, message, wall)
            return
        try:
            if self.logger is not None:
                if verdict is not None:
                    self._log_verdict(verdict)
                # the recording process finishes its file while the writer plots
                if self.logger is not None:
                    self.logger.end(stopped=status == "interrupted")
        finally:
            try:
                self.writer.close(status, message, wall, verdict)
            finally:
                if self.logger is not None:
                    try:
                        # a stopped run ends within 2 s: the recording then gets a short deadline
                        self.logger.close(stopped=status == "interrupted")
                    except RuntimeError as exc:
                        self._drop_logger("while closing", exc)
        if self.writer.error is not None and status not in ("failed", "interrupted"):
            raise self.writer.error


def _verdict_fields(verdict) -> dict:
    """summary.json's ``verdict`` (one of cosim.verdict.VERDICTS, null for a run that did not end),
    ``verdict_message`` (the sentence of the run's last line) and ``verdict_basis`` (its numbers)."""
    if verdict is None:
        return {"verdict": None}
    return {"verdict": verdict.verdict, "verdict_message": verdict.message, "verdict_basis": verdict.basis()}


def run_line(name: str, result: RunResult) -> str:
    """The last line of ``cosim run``: how the run ended, its verdict in words, and the controlled and
    learning RMS of its last iteration (its last current-input trial: a model_free probe is none)
    against iteration 0's."""
    from .verdict import iteration_number, iteration_rows

    rows = iteration_rows(result.metrics) or result.metrics
    last, first = rows[-1], rows[0]
    said = f"; {result.verdict.message}" if result.verdict is not None else ""
    return (f"{name}: {result.status}: {result.message}{said}; controlled RMS {last['z_rms']:.4g} at iteration "
            f"{iteration_number(last)} (iteration 0: {first['z_rms']:.4g}), learning RMS {last['e_rms']:.4g} "
            f"(iteration 0: {first['e_rms']:.4g}); results in {result.output}")


def _params_dict(params) -> dict:
    import dataclasses

    return {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}


@dataclass
class _State:
    """Where a run stands after trial k - 1: the next input and the metrics so far."""

    k: int
    u: np.ndarray
    metrics: list
    first: dict | None
    signals: list = field(default_factory=list)   # per completed trial, for re-logging
    verdict: tuple | None = None                  # (status, message) when a replayed trial ended the run


def _replay(recipe: Recipe, prepared: Prepared, folder, n_trials: int) -> _State:
    """Rebuild the learner's state from the completed trials on disk, without stepping the plant.

    Only trials the manifest lists, each checked against its checksum, its own trial number, the
    trial's sample count and time grid, and the channels the plant has now."""
    from .plant import Trial

    run_dir = folder.path
    status = folder.manifest.get("status")
    if status in ("diverged", "converged"):
        raise ResultsError(f"{run_dir}: the run ended {status} "
                           f"({'its learning error grew' if status == 'diverged' else 'at its tolerance'}); "
                           "there is nothing to resume: start it afresh with cosim run RECIPE --fresh --output "
                           f"{run_dir}")
    listed = folder.listed("trials/")
    done = 0
    while results.trial_file(done) in listed:
        done += 1
    if done == 0:
        raise ResultsError(f"{run_dir}: no completed trial to resume from (its manifest lists none)")
    if done > n_trials or (done == n_trials and status == "completed"):
        raise ResultsError(f"{run_dir}: all {done} trials are done already (--trials to run more)")
    # done == n_trials of a run stopped after its last trial landed: replayed, the run is just finished
    learner, r, t = prepared.learner, prepared.reference, prepared.time
    offset = r if recipe.plant.ilc_enters == "reference" else np.zeros_like(r)
    plant = prepared.plant
    u = learner.initial_input()
    metrics, first, kept = [], None, []
    # a measured trial may lack z (cosim step): its z metrics are recorded as not measured (cosim.manual)
    z_given = [((folder.manifest.get("measured") or {}).get(str(k)) or {}).get("z_measured", True) is not False
               for k in range(done)]
    for k in range(done):
        where = str(run_dir / results.trial_file(k))
        stored = results.decode_trial(folder.verified(results.trial_file(k)), k, where, samples=len(t))
        if not np.array_equal(stored["time"], t):
            raise ResultsError(f"{where}: its time grid differs from the trial's (step {plant.step:g} s)")
        try:
            outputs = stored["outputs"]
            measured = np.column_stack([outputs[n] for n in plant.measured_names])
            controlled = np.column_stack([outputs[n] for n in plant.controlled_names]) if z_given[k] else \
                np.full((len(t), len(plant.controlled_names)), np.nan)
            for name in ("u", "e", "e_z"):
                if stored[name].shape != (len(t), r.shape[1]):
                    raise KeyError(name)
        except KeyError as exc:
            raise ResultsError(f"{where}: lacks the signal {exc} of this run's plant and channels") from None
        policy = learner.in_trial(k, u) if hasattr(learner, "in_trial") else None
        if policy is not None and hasattr(policy, "replay"):   # as the trial ran (natively, say)
            policy.replay(measured)
        elif policy is not None:                     # let the policy see the trial again, sample by sample
            for n in range(len(measured)):
                policy.input(n)
                policy.observe(n, measured[n])
        u = stored["u"]
        trial = Trial(time=stored["time"], inputs=offset + u, measured=measured, controlled=controlled,
                      outputs=outputs)
        m = trial_metrics(stored["e"], stored["e_z"], first)
        first = first or m
        row = {"trial": k, **{key: v for key, v in m.items() if not key.startswith("_")},
               **_role_columns(learner, k, metrics), **_bound_columns(recipe, r, u)}
        if not all(z_given):
            row, raw = results.judged_row(row, z_given[k], bool(np.isfinite(first["_z_norm2"])), True), row
        metrics.append(row)
        kept.append(stored)
        verdict = _verdict(recipe, k, stored["e"], row if all(z_given) else raw, metrics, trial, plant)
        if verdict is not None:     # the run was stopped after this trial landed, before it ended the run
            return _State(k=k + 1, u=u, metrics=metrics, first=first, signals=kept, verdict=verdict)
        if k < n_trials - 1:
            u = learner.update(k, u, stored["e"], trial)
    return _State(k=done, u=u, metrics=metrics, first=first, signals=kept)


def _verdict(recipe: Recipe, k: int, e: np.ndarray, row: dict, metrics: list, trial, plant) -> tuple | None:
    """("diverged" or "converged", message) when trial k ends the run, else None."""
    if not np.isfinite(e).all():
        return "diverged", f"trial {k}: the learning error is not finite{_first_nonfinite(trial, plant)}: stopped"
    current = row.get("is_current_input", True)   # an auxiliary experiment is judged by no tolerance
    if k > 0 and current and row["e_rms"] > recipe.run.divergence_factor * metrics[0]["e_rms"]:
        return "diverged", (f"trial {k}: the learning error's RMS {row['e_rms']:.4g} is "
                            f"{row['e_rms'] / metrics[0]['e_rms']:.3g}x trial 0's {metrics[0]['e_rms']:.4g} "
                            f"(divergence_factor = {recipe.run.divergence_factor:g}): stopped, the ILC diverges")
    if recipe.run.tolerance > 0 and current and row["z_rms"] <= recipe.run.tolerance:
        return "converged", f"trial {k}: controlled RMS {row['z_rms']:.4g} <= tolerance {recipe.run.tolerance:g}"
    return None


def _trials(recipe: Recipe, prepared: Prepared, n_trials: int, run_index: int, sink, progress: Progress,
            on_trial, started: float, state: _State | None = None) -> RunResult:
    plant, learner, t, r, z_desired = (prepared.plant, prepared.learner, prepared.time, prepared.reference,
                                       prepared.z_desired)
    state = state or _State(k=0, u=learner.initial_input(), metrics=[], first=None)
    metrics, first, u = list(state.metrics), state.first, state.u
    status, message = "completed", f"{n_trials} trials completed"
    if hasattr(learner, "trial_role"):      # model_free: its iterations are what the user counts
        message = f"{n_trials} trials ({planned_iterations(learner, n_trials)} iterations) completed"
    offset = r if recipe.plant.ilc_enters == "reference" else np.zeros_like(r)
    k = state.k
    evaluation = None
    if state.verdict is not None:
        status, message = state.verdict
    try:
        for k in range(state.k, n_trials if state.verdict is None else state.k):
            policy = learner.in_trial(k, u) if hasattr(learner, "in_trial") else None
            if hasattr(plant, "next_trial"):    # a machine names its repetitions by trial
                plant.next_trial = k
            try:
                trial = plant.run_trial(offset + u, t0=0.0, feedback=_Offset(policy, offset) if policy else None)
            except PlantError as exc:   # keeps the class: FmuFailure (exit 4) stays one
                raise type(exc)(f"trial {k}: {exc}") from None
            if policy is not None:
                u = trial.inputs - offset          # what the learner applied, sample by sample
            y, z = trial.measured, trial.controlled
            signals = {"r": r, "u": u}
            if recipe.disturbance is not None and getattr(plant, "adds_disturbance", True):
                d_z, d_y, n = recipe.disturbance.realizations(recipe.run.seed, run_index, k, len(t), z.shape[1],
                                                              plant.step)
                y, z = y + d_y + n, z + d_z
                signals |= {"d": d_z, "n": n}
            e = r - y if recipe.plant.learn_from == "measured" else z_desired - z
            z_error = z_desired - z
            m = trial_metrics(e, z_error, first)
            if first is None:
                first = m
            row = {"trial": k, **{key: v for key, v in m.items() if not key.startswith("_")},
                   **_role_columns(learner, k, metrics), **_bound_columns(recipe, r, u)}
            metrics.append(row)
            signals |= {"y": y, "z": z, "e": e, "z_d": z_desired, "e_z": z_error}
            if sink is not None:
                sink.trial(k, t, signals, metrics, trial.outputs)
                if getattr(plant, "lands_each_trial", False):
                    sink.writer.flush()
            if on_trial is not None:
                on_trial(k, signals)
            progress.update(k, row["e_rms"], row["z_rms"], row)
            verdict = _verdict(recipe, k, e, row, metrics, trial, plant)
            if verdict is not None:
                status, message = verdict
                break
            if k < n_trials - 1:
                with np.errstate(over="ignore", invalid="ignore"):   # the FMU's status reports what overflows
                    u = learner.update(k, u, e, trial)
                _check_shape(u, r, recipe)
            if sink is not None:
                sink.finish(metrics, "running", f"{k + 1} of {n_trials} trials done", started, final=False)
        if recipe.evaluate is not None and status in ("completed", "converged"):
            evaluation = evaluate_transfer(recipe, prepared, u)
            if sink is not None:
                sink.writer.summary["evaluation"] = evaluation
    except CosimError as exc:
        status, message = "failed", str(exc)
        raise
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted during trial {len(metrics)}"
        raise
    except Exception as exc:
        status, message = "failed", f"internal error in trial {len(metrics)}: {type(exc).__name__}: {exc}"
        raise
    finally:
        progress.close()
        from .verdict import judge

        verdict = judge(metrics, status, recipe.run.tolerance, message)
        if sink is not None:
            sink.finish(metrics, status, message, started, final=True, verdict=verdict)
    return RunResult(status=status, message=message, output=None, metrics=metrics,
                     wall_time=wallclock.perf_counter() - started, evaluation=evaluation, verdict=verdict)


def _check_evaluate(recipe: Recipe, step: float, plant: FmuPlant | None = None) -> None:
    """[evaluate] step, when given, must be the plant's; with ``plant``, its reference is generated once and
    checked as [reference] is (before the first trial, so a bad one does not wait for the last)."""
    spec = recipe.evaluate
    if spec is None:
        return
    if spec.step is not None and abs(spec.step - step) > 1e-12 * step:
        raise RecipeError(f"{recipe.path}: [evaluate] step: the evaluation trial runs at the plant's step {step:g} s "
                          f"but step = {spec.step:g} s: expected the same sample time (the learned feedforward is in "
                          f"samples of {step:g} s)")
    if plant is not None:
        _, r, z = _evaluation_reference(recipe, plant)
        if r.shape[1] != len(plant.input_names) or z.shape[1] != len(plant.controlled_names):
            raise RecipeError(f"{recipe.path}: [evaluate]: the reference has {r.shape[1]} channel(s) but the plant "
                              f"{len(plant.input_names)} ILC input(s): expected the channels of [reference]")


def _evaluation_reference(recipe: Recipe, plant: FmuPlant):
    """t, r* and z*_d of [evaluate], with [reference]'s checks (their messages naming [evaluate])."""
    import dataclasses

    try:
        return _reference(dataclasses.replace(recipe, reference=recipe.evaluate.reference), plant, trials=1)
    except RecipeError as exc:
        raise RecipeError(str(exc).replace(": [reference]", ": [evaluate]", 1)) from None


def evaluate_transfer(recipe: Recipe, prepared: Prepared, u_last: np.ndarray) -> dict:
    """The ``[evaluate]`` trial: the recipe's plant on another reference r*, with no learning, three times.

    - ``e_rms`` (and ``z_rms``): with the learned feedforward, ``learner.feedforward(r*)`` (a basis
      learner's Psi(r*) theta); a learner without one replays its signal as below;
    - ``e_rms_without``: with no ILC signal (u = 0; u = r* when the ILC signal is the plant input);
    - ``e_rms_reused``: the last trial's ILC signal u_K of the training reference replayed on r*
      (cut to N*, or held at its last value past its end) — what a plain ILC has to offer a new task.

    Errors as in the trials: e = r* - y (or z*_d - z, ``learn_from = "controlled"``), z_rms on the
    controlled outputs; no disturbance is added.

    Parameters
    ----------
    recipe : Recipe
        The recipe, with its ``[evaluate]`` section.
    prepared : Prepared
        The run's open plant and trained learner.
    u_last : ndarray, shape (N, channels)
        The ILC signal of the last training trial.

    Returns
    -------
    dict
        ``samples``, ``feedforward`` ("learned" or "replayed"), ``e_rms``, ``e_rms_without``,
        ``e_rms_reused``, the same for ``z_rms``, and ``theta`` for a basis learner: summary.json's
        ``evaluation``.
    """
    plant, learner = prepared.plant, prepared.learner
    where = f"{recipe.path}: [evaluate]"
    _check_evaluate(recipe, plant.step)
    t, r, z_desired = _evaluation_reference(recipe, plant)
    if r.shape[1] != prepared.reference.shape[1]:
        raise RecipeError(f"{where}: the reference has {r.shape[1]} channel(s) but the training reference "
                          f"{prepared.reference.shape[1]}: expected the same channels")
    n = len(t)
    reused = np.vstack([u_last[:n], np.repeat(u_last[-1:], max(0, n - len(u_last)), axis=0)])
    feedforward = getattr(learner, "feedforward", None)
    learned = feedforward(r) if feedforward is not None else reused
    entering = recipe.plant.ilc_enters == "reference"
    offset = r if entering else np.zeros_like(r)
    out: dict = {"samples": n, "feedforward": "learned" if feedforward is not None else "replayed"}
    feed = getattr(plant, "use_reference", None)   # a system takes r* at its inputs (ilc_enters = "connection")
    for suffix, u in (("", learned), ("_without", r if recipe.plant.ilc_enters == "input" else np.zeros_like(r)),
                      ("_reused", reused)):
        try:
            if feed is not None:
                feed(r)
            trial = plant.run_trial(offset + u, t0=0.0)
        except PlantError as exc:
            raise type(exc)(f"the [evaluate] trial: {exc}") from None
        finally:
            if feed is not None:
                feed(prepared.reference)
        e = r - trial.measured if recipe.plant.learn_from == "measured" else z_desired - trial.controlled
        out[f"e_rms{suffix}"] = float(np.sqrt(np.mean(e**2)))
        out[f"z_rms{suffix}"] = float(np.sqrt(np.mean((z_desired - trial.controlled) ** 2)))
    table = getattr(learner, "theta_table", None)
    if table is not None:
        out["theta"] = table()
    return out


def _role_columns(learner, k: int, rows: list[dict]) -> dict:
    """The metrics columns of a learner whose trials are not all of its current input (its
    ``trial_role(k)``, see cosim.learners): ``is_current_input`` and ``iteration``, the number of the
    learner's iteration the trial belongs to; none for any other learner.  ``rows``: the trials before k."""
    role = getattr(learner, "trial_role", None)
    if role is None:
        return {}
    current = role(k) == "current"
    done = sum(1 for row in rows if row.get("is_current_input"))
    return {"is_current_input": current, "iteration": done + int(current) - 1}


def _bound_columns(recipe: Recipe, r: np.ndarray, u: np.ndarray) -> dict:
    """The metrics columns of a learner with input bounds: per bounded channel its peak |plant input|,
    the margin to its bounds and its peak step (cosim.bounds.InputBounds.metrics); none otherwise."""
    bounds = InputBounds.of(recipe.learner.params, r.shape[1], recipe.plant.ilc_enters)
    return bounds.metrics(u, r) if bounds is not None else {}


def _first_nonfinite(trial, plant) -> str:
    """Where a trial's outputs first stop being numbers, as ' (output y is nan from t = 1.5 s on)'."""
    for name, values in trial.outputs.items():
        bad = np.nonzero(~np.isfinite(values))[0]
        if len(bad):
            return f" ({plant.label}: output {name} is {values[bad[0]]} from t = {trial.time[bad[0]]:.6g} s on)"
    return ""


class _Offset:
    """Adds the reference to an in-trial policy's ILC signal when it enters at the reference."""

    def __init__(self, policy, offset: np.ndarray):
        self.policy, self.offset = policy, offset

    def input(self, n: int) -> np.ndarray:
        return self.offset[n] + self.policy.input(n)

    def observe(self, n: int, y: np.ndarray) -> None:
        self.policy.observe(n, y)

    def native_plan(self):
        """The policy's description for the native trial loop (cosim.fmu.native), with the offset, or None."""
        plan = getattr(self.policy, "native_plan", None)
        return plan(self.offset) if plan is not None else None


def _check_shape(u: np.ndarray, r: np.ndarray, recipe: Recipe) -> None:
    if u.shape != r.shape:
        raise CosimError(f"learner '{recipe.learner.kind}' returned u of shape {u.shape} but the trial is "
                         f"{r.shape}: expected the same shape")
