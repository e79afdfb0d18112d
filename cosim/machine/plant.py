"""The machine in the trial loop: stands where the FMU plant's trial is stepped.

:func:`attach` connects to the recipe's ``[machine]``, checks its nodes against the recipe before
trial 0, and returns a :class:`MachinePlant`: the recipe's plant (its names, units, step and label,
the model the learner was built on) whose ``run_trial`` runs a repetition on the machine.  The
trial loop (cosim.loop) treats it like any plant, with three differences it asks the plant for:
the recipe's ``[disturbance]`` is not added (the machine's measurements hold its own), each trial is
on disk with its checksum before the next input is computed (``lands_each_trial``), and a trial
without the controlled outputs records them as not measured (``z_measured``).
"""

from __future__ import annotations

import numpy as np

from ..errors import RecipeError
from .opcua import MachineError, MachineMismatch, OpcuaMachine
from .section import check_against_plant, z_from_machine

__all__ = ["MachineError", "MachineMismatch", "MachinePlant", "attach", "limits_of", "guard"]


class MachinePlant:
    """The recipe's plant, with its trials run on the machine.  Everything but ``run_trial`` and
    ``close`` is the recipe's plant's (the summary names its FMU as the model of the machine)."""

    lands_each_trial = True
    adds_disturbance = False

    def __init__(self, plant, machine: OpcuaMachine, recipe, limits: tuple, reference: np.ndarray | None = None):
        self._plant, self.machine, self._recipe, self._limits = plant, machine, recipe, limits
        # u_k is the table less r when the ILC signal enters at the reference (du_max bounds u_k)
        self._offset = reference if recipe.plant.ilc_enters == "reference" else None
        self.z_measured = z_from_machine(recipe.machine, plant)
        self.label = f"{plant.label} on the machine {recipe.machine.endpoint}"

    def __getattr__(self, name):
        return getattr(self._plant, name)

    def run_trial(self, u, t0=0.0, feedback=None, k: int | None = None, ilc: np.ndarray | None = None):
        from ..plant import Trial

        if feedback is not None:
            raise RecipeError(f"{self._recipe.path}: [machine]: learner '{self._recipe.learner.kind}' acts inside "
                              "the trial, sample by sample; a machine runs whole repetitions")
        u = np.asarray(u, dtype=float)
        k = self.next_trial if k is None else k
        plant = self._plant
        if ilc is None:
            ilc = u - self._offset[: len(u)] if self._offset is not None else u
        guard(u, ilc, self._limits, plant.input_names, f"{self._recipe.path}: [machine]", k, plant.step)
        table = {name: u[:, i] for i, name in enumerate(plant.input_names)}
        got = self.machine.run_repetition(k, table, len(u))
        self.next_trial = k + 1
        t = plant.time_vector(len(u), 0.0 if t0 is None else t0)
        n = len(u)
        measured = np.column_stack([got[name] for name in plant.measured_names])
        controlled = np.column_stack([got[name] for name in plant.controlled_names]) if self.z_measured else \
            np.full((n, len(plant.controlled_names)), np.nan)
        outputs = {name: got[name] for name in plant.recorded_names if name in got}
        return Trial(time=t, inputs=u, measured=measured, controlled=controlled, outputs=outputs)

    #: the trial the next repetition is (the loop sets it; a resumed run starts past its done trials)
    next_trial = 0

    def close(self) -> None:
        try:
            self.machine.close()
        finally:
            self._plant.close()


def limits_of(recipe, channels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u_min, u_max, du_max) per channel: ``[machine]``'s, else the learner's keys of those names, else
    unbounded.  u_min/u_max bound the applied table, du_max the ILC signal's change per sample (as the
    constrained learner reads them)."""
    where = f"{recipe.path}: [machine]"
    out = []
    for key, default in (("u_min", -np.inf), ("u_max", np.inf), ("du_max", np.inf)):
        value = getattr(recipe.machine, key)
        if value is None:
            value = getattr(recipe.learner.params, key, None)
        if value is None:
            out.append(np.full(channels, default))
            continue
        values = np.atleast_1d(np.asarray([default if v is None else v for v in np.atleast_1d(value)], dtype=float))
        if len(values) == 1:
            values = np.repeat(values, channels)
        if len(values) != channels:
            raise RecipeError(f"{where} {key}: expected one value or one per ILC input ({channels}) but found "
                              f"{len(values)}")
        out.append(values)
    lo, hi, _ = out
    bad = np.nonzero(lo > hi)[0]
    if len(bad):
        raise RecipeError(f"{where}: u_min = {lo[bad[0]]:g} > u_max = {hi[bad[0]]:g} (channel {bad[0]}): expected "
                          "u_min <= u_max")
    return tuple(out)


def guard(applied: np.ndarray, ilc: np.ndarray | None, limits: tuple, names: list[str], where: str, k: int,
          step: float) -> None:
    """RecipeError naming the first sample and channel where trial k's table breaks the declared limits,
    before anything of it is written.  ``ilc`` is u_k (for du_max; None: the table is u_k)."""
    lo, hi, du = limits
    ilc = applied if ilc is None else ilc
    for ch, name in enumerate(names):
        column = applied[:, ch]
        checks = [("not finite", ~np.isfinite(column), None),
                  (f"below u_min = {lo[ch]:g}", column < lo[ch], column),
                  (f"above u_max = {hi[ch]:g}", column > hi[ch], column)]
        if np.isfinite(du[ch]) and len(ilc) > 1:
            change = np.abs(np.diff(ilc[:, ch]))
            checks.append((f"a change of the ILC signal past du_max = {du[ch]:g} per sample",
                           np.concatenate([[False], change > du[ch]]), np.concatenate([[0.0], change])))
        for what, bad, shown in checks:
            if bad.any():
                n = int(np.argmax(bad))
                value = "" if shown is None else f" ({shown[n]:.6g})"
                raise RecipeError(f"{where}: trial {k}'s table for {name} is {what} at sample {n} (t = {n * step:g} s)"
                                  f"{value}: refused before it was written to the machine")


def attach(recipe, prepared, samples: int):
    """Connect to the recipe's machine, check it, and return ``prepared`` with the machine as its plant.

    The connection is the first thing done (unreachable: MachineError, exit 4); then every node is
    checked (MachineMismatch, one line per mismatch, exit 2).  Nothing is written to the machine."""
    import dataclasses

    where = f"{recipe.path}: [machine]"
    plant = prepared.plant
    if recipe.plant.ilc_enters == "connection":
        raise RecipeError(f"{where}: [plant] ilc_enters = 'connection' adds u_k inside a system of FMUs; a machine "
                          "takes whole input tables: expected 'reference' or 'input'")
    if recipe.evaluate is not None:
        raise RecipeError(f"{where}: [evaluate] runs three more trials on another reference, of other lengths than "
                          "the machine's arrays: expected no [evaluate] in a [machine] recipe (evaluate the learned "
                          "feedforward on the FMU, in the same recipe without [machine])")
    check_against_plant(recipe.machine, plant, recipe.plant.learn_from, where)
    if hasattr(prepared.learner, "in_trial"):
        raise RecipeError(f"{where}: learner '{recipe.learner.kind}' acts inside the trial, sample by sample "
                          "(in_trial); a machine runs whole repetitions: expected a learner that updates between "
                          "trials")
    limits = limits_of(recipe, len(plant.input_names))
    machine = OpcuaMachine(recipe.machine, recipe.base, where)
    try:
        machine.connect()
        from ..results import ColumnNames

        declared = {name: entry.get("unit", "") for name, entry in (getattr(plant, "units", {}) or {}).items()}
        units = {**declared, **ColumnNames.from_plant(plant).units}     # the FMU's, else the recipe's
        machine.check(samples, units)
    except BaseException:
        machine.close()
        raise
    return dataclasses.replace(prepared, plant=MachinePlant(plant, machine, recipe, limits, prepared.reference))
