"""The learner's model as an FMU: a trial map and its Jacobian products H v and H' w.

``[model] kind = "fmu"`` names an FMU (a bundled plant or a path), usually the plant's own with
nominal parameters that differ from the true plant's.  :class:`FmuModel` runs it as the learner's
model of the trial, ``F(u) = y`` on the recipe's ILC inputs and learned outputs, and offers the
interface every Jacobian learner (cosim.learners.gradient, cosim.learners.basis) uses; the linear
:class:`cosim.models.NominalModel` offers the same one:

- ``linearize(u)``: the point the products below are taken at (one model trial, F(u));
- ``jvp(v)``: H v, a directional central finite difference on the model FMU,
  (F(u + h v) - F(u - h v)) / (2 h): two model trials, each one native call (cosim.fmu.native);
- ``vjp(w)``: H' w, from the lifted Jacobian H at the linearization point;
- ``lifted()``: H itself, (N c) x (N c), formed column by column by central differences (two model
  trials per column; ``columns = "forward"``: one).

Choice of H' w (documented in recipes/README.md): the lifted Jacobian, formed column by column, one
or two model trials of a unit impulse each.  A black-box FMU gives no access to its state equations, so
its linear time-varying linearization along the trajectory *is* this set of time-varying impulse
responses (H is block lower triangular: an input at sample j moves no output before it); the
learners re-form it every ``relinearize`` trials.  It costs N x channels columns and (N c)^2
doubles, refused by the memory budget beyond what fits.  Where the FMU can get and set its state
(an in-process FMI 2.0 co-simulation FMU), the base trial saves the state before every sample
(one native call and one fmi2GetFMUstate per sample) and the column of sample j restores it and
steps only samples j .. N-1 natively: half the samples of whole trials.  Elsewhere (FMI 3.0, an
isolated FMU) every column is a whole trial.

Vectors are (N, channels) arrays like the trial's signals; the lifted index of sample t of channel
c is ``c N + t`` (channel blocks).
"""

from __future__ import annotations

import time
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CosimError, RecipeError
from .paths import names_fmu_file
from .tables import meta


@dataclass(frozen=True)
class FmuSpec:
    """An FMU as the learner's model of the whole trial (all channels at once): a bundled plant name
    or a path (relative to the recipe), with its own parameters, on the recipe's [plant] ILC inputs
    and learned outputs. For the gradient, gauss_newton and basis learners."""

    fmu: str = field(metadata=meta(doc="a bundled plant name or a path to a .fmu file (relative to the recipe)"))
    parameters: dict = field(default_factory=dict, metadata=meta(doc="the model FMU's parameters by name (its "
                                                                      "nominal values)"))
    fmi_version: int | None = field(default=None, metadata=meta(doc="2 or 3: which build of a bundled plant",
                                                                  ge=2, le=3))
    fd_step: float = field(default=1e-6, metadata=meta(
        doc="finite-difference step, relative to max(1, the largest |input|)", gt=0.0, le=0.1))
    columns: typing.Literal["central", "forward"] = field(default="central", metadata=meta(
        doc="the lifted Jacobian's columns by central differences (two model trials each, error ~1e-10) or forward "
            "ones (one trial each, error ~fd_step)"))


class FmuModel:
    """The model FMU's trial map and Jacobian products (see the module docstring).

    Parameters
    ----------
    plant : FmuPlant
        The open model FMU, its inputs the recipe's ILC inputs and its ``measured`` the learned outputs.
    offset : ndarray (N, c)
        Added to u to make the model's input (r when the ILC signal enters at the reference, else 0).
    fd_step : float
        Relative finite-difference step.
    """

    kind = "fmu"

    def __init__(self, plant, offset: np.ndarray, fd_step: float = 1e-6, source: str = "", columns: str = "central"):
        self.plant, self.offset, self.fd_step, self.source = plant, np.asarray(offset, float), fd_step, source
        self.columns = columns
        self.trials = 0            # model trials run so far (whole ones, and partial ones from a snapshot)
        self.samples = 0           # samples stepped in them
        self.seconds = 0.0         # and the time they took
        self._u = None
        self._y = None
        self._J = None

    @property
    def n_samples(self) -> int:
        return self.offset.shape[0]

    @property
    def n_channels(self) -> int:
        return self.offset.shape[1]

    def output(self, u: np.ndarray) -> np.ndarray:
        """F(u): the model's learned outputs (N, c) for the ILC signal u (one model trial)."""
        started = time.perf_counter()
        try:
            trial = self.plant.run_trial(self.offset + u, t0=0.0)
        except CosimError as exc:
            raise type(exc)(f"[model] fmu: a model trial failed: {exc}") from None
        self.trials += 1
        self.samples += len(u)
        self.seconds += time.perf_counter() - started
        return trial.measured

    def _step(self, u: np.ndarray) -> float:
        return self.fd_step * max(1.0, float(np.max(np.abs(self.offset + u))))

    def linearize(self, u: np.ndarray) -> None:
        """Take the products at u from now on (the lifted Jacobian is re-formed when next needed)."""
        u = np.array(u, dtype=float)
        if self._u is not None and np.array_equal(u, self._u):
            return
        self._u, self._y, self._J = u, self.output(u), None

    def _require(self) -> np.ndarray:
        if self._u is None:
            raise RuntimeError("FmuModel: linearize(u) before the Jacobian products")
        return self._u

    def jvp(self, v: np.ndarray) -> np.ndarray:
        """H v by a central difference along v (two model trials; zero for v = 0)."""
        u = self._require()
        v = np.asarray(v, dtype=float)
        scale = float(np.max(np.abs(v)))
        if scale == 0:
            return np.zeros_like(v)
        h = self._step(u) / scale
        return (self.output(u + h * v) - self.output(u - h * v)) / (2.0 * h)

    def lifted(self, n: int | None = None) -> np.ndarray:
        """The lifted Jacobian H (N c x N c) at the linearization point, column by column: central
        (or forward, ``[model] columns``) differences of a unit impulse at each sample and channel
        (``n``, for the signature of NominalModel.lifted, is ignored)."""
        u = self._require()
        if self._J is None:
            from .budget import check_memory

            n, c = u.shape
            check_memory(2.0 * (n * c) ** 2 * 8, f"the lifted Jacobian of the [model] FMU on N = {n} samples x {c} "
                         "channel(s) ((N c)^2 doubles)", "[model] fmu")
            J = np.zeros((n * c, n * c))
            h = self._step(u)
            stepper = self._snapshot_stepper()
            if stepper is not None:
                self._J = self._lifted_from_snapshots(stepper, u, h, J)
                return self._J
            for ch in range(c):
                for j in range(n):
                    probe = u.copy()
                    probe[j, ch] += h
                    if self.columns == "forward":
                        dy = (self.output(probe) - self._y) / h
                    else:
                        other = u.copy()
                        other[j, ch] -= h
                        dy = (self.output(probe) - self.output(other)) / (2.0 * h)
                    J[:, ch * n + j] = dy.ravel(order="F")
            self._J = J
        return self._J

    def _snapshot_stepper(self):
        """The plant's native stepper when columns can start from saved FMU states (an in-process FMI 2.0
        co-simulation FMU that can get and set its state), else None."""
        from .plant import FmuPlant

        plant = self.plant
        if not isinstance(plant, FmuPlant) or plant.fmi_version != 2 or plant.model_exchange or not plant.native:
            return None
        cs = plant.model_description.coSimulation
        if cs is None or not cs.canGetAndSetFMUstate:
            return None
        return plant._native_stepper()

    def _run(self, stepper, x: np.ndarray, out: np.ndarray, begin: int, end: int) -> None:
        status, at, call = stepper.run(x, out, 0.0, self.plant.step, begin=begin, end=end)
        self.samples += end - begin
        if status:
            from .errors import FmuFailure

            raise FmuFailure(f"[model] fmu: {self.plant.label}: {call} returned status {status} at sample {at} while "
                             f"forming the Jacobian{self.plant._last_log()}")

    def _lifted_from_snapshots(self, stepper, u: np.ndarray, h: float, J: np.ndarray) -> np.ndarray:
        """The columns of H, each from the FMU state saved before its sample: the base trial is stepped one
        sample per native call with fmi2GetFMUstate after each, and the column of sample j (j > 0) restores
        the state of j and steps only samples j .. N-1 natively (an input at j moves no output before j)."""
        started = time.perf_counter()
        plant = self.plant
        fmu = plant._fmi.fmu
        n, c = u.shape
        x = np.ascontiguousarray(self.offset + u, dtype=float)
        out = np.empty((n, len(plant.recorded_names)))
        pick = [plant.recorded_names.index(name) for name in plant.measured_names]
        states = []
        try:
            plant._begin(0.0)
            for t in range(n):
                self._run(stepper, x, out, t, t + 1)
                if t < n - 1:
                    states.append(fmu.getFMUstate())      # states[j - 1]: the FMU before sample j
            self.trials += 1
            base = out[:, pick]

            def probe(j: int, ch: int, delta: float) -> np.ndarray:
                xp = x.copy()
                xp[j, ch] += delta
                if j == 0:
                    return self.output(xp - self.offset)
                fmu.setFMUstate(states[j - 1])
                o = out.copy()
                self._run(stepper, xp, o, j, n)
                self.trials += 1
                return o[:, pick]

            for ch in range(c):
                for j in range(n):
                    if self.columns == "forward":
                        dy = (probe(j, ch, h) - base) / h
                    else:
                        dy = (probe(j, ch, h) - probe(j, ch, -h)) / (2.0 * h)
                    J[:, ch * n + j] = dy.ravel(order="F")
        finally:
            for state in states:
                fmu.freeFMUstate(state)
        self.seconds += time.perf_counter() - started
        return J

    def vjp(self, w: np.ndarray) -> np.ndarray:
        """H' w from the lifted Jacobian at the linearization point."""
        J = self.lifted()
        w = np.asarray(w, dtype=float)
        return (J.T @ w.ravel(order="F")).reshape(w.shape, order="F")

    def close(self) -> None:
        self.plant.close()


def open_fmu_model(spec: FmuSpec, recipe, plant, reference: np.ndarray) -> FmuModel:
    """The [model] FMU of ``recipe`` on its ILC inputs and learned outputs.

    Parameters
    ----------
    spec : FmuSpec
        The parsed ``[model]`` table.
    recipe : Recipe
    plant : FmuPlant
        The recipe's open plant (its step, ILC inputs and learned outputs are the model's).
    reference : ndarray, shape (N, channels)
        r, the model's input offset when the ILC signal enters at the reference.

    Returns
    -------
    FmuModel

    Raises
    ------
    RecipeError
        One line naming the inputs and outputs the model FMU lacks (and what it has).
    """
    from .plant import open_plant

    where = f"{recipe.path}: [model] (fmu)"
    if recipe.model is not None and len(recipe.model.channels) != 1:
        raise RecipeError(f"{where}: an FMU model covers every channel at once: expected one [model] table but "
                          f"found channels = [...] of {len(recipe.model.channels)}")
    from .fmu.sandbox import policy_of

    fmu = spec.fmu
    if names_fmu_file(fmu) and not Path(fmu).is_absolute():
        fmu = str(recipe.base / fmu)
    learned = plant.measured_names if recipe.plant.learn_from == "measured" else plant.controlled_names
    try:   # first with its own defaults, to say in one line what it lacks
        model = open_plant(fmu, fmi_version=spec.fmi_version, parameters=spec.parameters, step=plant.step,
                           isolate=recipe.plant.isolate, accept_step=recipe.plant.accept_step,
                           sandbox=policy_of(recipe))
    except CosimError as exc:
        raise type(exc)(f"{where} fmu = '{spec.fmu}': {exc}") from None
    try:
        from .fmu.variables import MEASURABLE_TYPES, REAL_TYPES

        has_in = model.layout.names(REAL_TYPES, ("input",))
        has_out = model.layout.names(MEASURABLE_TYPES, ("output", "local"))
    finally:
        model.close()
    lacks_in = [n for n in plant.input_names if n not in has_in]
    lacks_out = [n for n in learned if n not in has_out]
    if lacks_in or lacks_out:
        from .errors import did_you_mean

        parts = []
        for lacks, has, what, key in ((lacks_in, has_in, "input", "ilc_input"), (lacks_out, has_out, "output",
                                                                                  recipe.plant.learn_from)):
            if lacks:
                parts.append(f"the {what}(s) {', '.join(lacks)} ([plant] {key}){did_you_mean(lacks[0], has)} "
                             f"(it has: {', '.join(has) or 'none'})")
        raise RecipeError(f"{where} fmu = '{spec.fmu}': the model FMU lacks {' and '.join(parts)}: expected the "
                          "recipe's ILC inputs and learned outputs")
    try:
        model = open_plant(fmu, fmi_version=spec.fmi_version, inputs=plant.input_names, measured=learned,
                           controlled=learned, parameters=spec.parameters, step=plant.step,
                           isolate=recipe.plant.isolate, accept_step=recipe.plant.accept_step,
                           sandbox=policy_of(recipe))
    except CosimError as exc:
        raise type(exc)(f"{where} fmu = '{spec.fmu}': {exc}") from None
    offset = reference if recipe.plant.ilc_enters == "reference" else np.zeros_like(reference)
    return FmuModel(model, offset, spec.fd_step, source=f"fmu {spec.fmu}", columns=spec.columns)


def dot_test(model, u: np.ndarray, seed: int = 0) -> float:
    """The adjoint test of a model's products at ``u``.

    Parameters
    ----------
    model : FmuModel or NominalModel
    u : ndarray, shape (N, channels)
        The linearization point.
    seed : int
        Seed of the random smooth (cumulated Gaussian) v and w.

    Returns
    -------
    float
        |<H v, w> - <v, H' w>| / |<H v, w>|.
    """
    rng = np.random.default_rng(seed)
    model.linearize(u)
    v = np.cumsum(rng.standard_normal(u.shape), axis=0) / np.sqrt(len(u))
    w = np.cumsum(rng.standard_normal(u.shape), axis=0) / np.sqrt(len(u))
    a = float(np.sum(model.jvp(v) * w))
    b = float(np.sum(v * model.vjp(w)))
    return abs(a - b) / abs(a)


