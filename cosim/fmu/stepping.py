"""How an FMU plant runs a trial: the Python sample loop, or one call into the native stepper.

:class:`TrialStepping` holds the trial methods of :class:`cosim.fmu.plant.FmuPlant`; the plant
supplies what they step (its FMI adapter ``_fmi``, its :class:`~cosim.fmu.variables.Transfers`
``_transfers``, its :class:`~cosim.fmu.parameters.ParameterTable` ``_parameter_table``, the chosen
names, ``step``, ``start_time``, ``label`` and ``log``).

Sample convention: ``inputs[n]`` is applied at ``time[n]`` and held until ``time[n+1]``;
``outputs[n]`` are the FMU's outputs at ``time[n]`` after ``inputs[n]`` is set.  A trial of N
samples therefore makes N - 1 communication steps, the time of sample ``n`` computed as
``t0 + n*h`` (never accumulated).  A trial without in-trial ``feedback`` runs in one native call
(:mod:`cosim.fmu.native`) over the FMU's own function pointers, with bit-identical results; a
model-exchange FMU, one with array variables and one whose inputs or recorded outputs are not all
doubles (a Float32, an integer) always use the Python loop.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from ..errors import FmuFailure, PlantError
from .model_exchange import StepFailed
from .trial import Trial, TrialClock


class TrialStepping(TrialClock):
    """The trial methods of an FMU plant: run a trial, natively or sample by sample, and report a
    failed FMI call as one line."""

    def _as_input(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.ndim == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != self.n_inputs or u.shape[0] < 1:
            raise PlantError(f"{self.label}: trial input has shape {u.shape} but the plant has {self.n_inputs} "
                             f"input(s) ({', '.join(self.input_names)}): expected (N, {self.n_inputs}) with N >= 1")
        return u

    def _samples(self, u: np.ndarray, t0: float, feedback=None) -> Iterator[np.ndarray]:
        """Run one trial, yielding the recorded outputs of each sample as soon as they are known.

        With ``feedback``, row n of ``u`` is replaced by ``feedback.input(n)`` before it is set, and
        ``feedback.observe(n, measured)`` gets the measured outputs of sample n once they are read."""
        fmi, h, transfers = self._fmi, self.step, self._transfers
        n_samples = len(u)
        try:
            self._begin(t0)
            n_measured = len(self.measured_names)
            for n in range(n_samples):
                if feedback is not None:
                    u[n] = feedback.input(n)
                if transfers.pos_in is None:
                    transfers.buf_in[:] = u[n]
                else:
                    transfers.view_in[transfers.pos_in] = u[n]
                transfers.write(fmi)
                if n == 0:
                    fmi.exit_init()
                transfers.read(fmi)
                if transfers.pos_out is None:
                    row = np.frombuffer(transfers.buf_out, dtype=float).copy()
                else:
                    row = transfers.view_out[transfers.pos_out]
                if feedback is not None:
                    feedback.observe(n, row[:n_measured])
                yield row
                if n < n_samples - 1:
                    fmi.do_step(t0 + n * h, h)
        except PlantError:
            raise
        except Exception as exc:
            n = locals().get("n")
            raise self._fault(exc, t0 + n * h if n is not None else t0, u[n] if n is not None else None) from None

    def _begin(self, t0: float) -> None:
        """Reset (after the first trial), set the parameters and enter initialization mode at ``t0``."""
        fmi = self._fmi
        self.log.new_trial()
        if not self._fresh:
            fmi.reset()
        self._fresh = False
        fmi.start(t0)
        self._parameter_table.apply(fmi, t0)

    def _native_stepper(self):
        """The compiled whole-trial loop for this instance (cosim.fmu.native), or None to use Python
        (always for a model-exchange FMU: its steps are integrated in Python, see Fmi2ME)."""
        if self.model_exchange or self.layout.arrays or self._transfers.typed:
            return None   # the native loop moves one double per value reference
        if self._stepper is None:
            from . import native

            lib = native.library()
            if lib is None:
                return None
            self._stepper = native.Stepper(lib, self.fmi_version, self._fmi.fmu.dll, self._fmi.c,
                                           self._transfers.vr_in, self._transfers.vr_out)
        return self._stepper

    def _native_plan(self, feedback, u: np.ndarray):
        """The native description of an in-trial ``feedback`` policy (its ``native_plan()``, e.g.
        cosim.fmu.native.FnoilcPlan) when this plant can run it natively, else None (the Python loop)."""
        describe = getattr(feedback, "native_plan", None)
        if describe is None or not self.native or self._native_stepper() is None:
            return None
        plan = describe()
        if plan is None or plan.u.shape != u.shape or plan.n_channels > len(self.measured_names):
            return None
        return plan

    def _run_native(self, stepper, u: np.ndarray, t0: float, out: np.ndarray, plan=None) -> None:
        """One trial in one native call; the same sample convention, results and errors as _samples.
        With ``plan`` (an in-trial policy, see _native_plan) ``u`` receives the inputs applied."""
        n = None
        try:
            self._begin(t0)
            if plan is None:
                status, n, call = stepper.run(u, out, t0, self.step)
            else:
                status, n, call = stepper.run_fnoilc(plan, u, out, t0, self.step)
            if status:
                from fmpy.fmi1 import FMICallException

                raise FMICallException(function=call, status=status)
        except PlantError:
            raise
        except Exception as exc:
            raise self._fault(exc, t0 + n * self.step if n is not None else t0,
                              u[n] if n is not None and 0 <= n < len(u) else None) from None

    def _fault(self, exc: Exception, t: float, u_row=None) -> PlantError:
        """One line for a failed FMI call at trial time t: the call, when, and what the FMU said.

        A call that fails while the trial runs is the FMU failing (:class:`FmuFailure`, exit code 4) —
        unless the input of that sample (``u_row``) is not finite: an FMU that refuses inf or nan is
        right to, and the fault is the learner's (a :class:`PlantError`, exit code 2)."""
        text = str(exc).rstrip(".")
        when = (f"in the step from t = {t:.6g} s to {t + self.step:.6g} s" if "DoStep" in text or isinstance(exc, StepFailed)
                else f"at trial time t = {t:.6g} s")
        cls = PlantError if u_row is not None and not np.isfinite(u_row).all() else FmuFailure
        return cls(f"{self.label}: {text} ({when}){self._last_log()}")

    def run_trial(self, u, t0: float | None = None, feedback=None) -> Trial:
        """Run one trial from the input array ``u`` (shape (N,) or (N, n_inputs)).

        ``feedback`` (optional) computes the input inside the trial, sample by sample: an object
        with ``input(n) -> row`` and ``observe(n, measured_row)``; ``u`` then only gives the shape and
        the trial's ``inputs`` are what was applied.  A policy that also offers ``native_plan()``
        (F-NOILC's, cosim.fmu.native.FnoilcPlan) runs inside the native loop, when it is available."""
        u = self._as_input(u).copy()
        t0 = self.start_time if t0 is None else float(t0)
        out = np.empty((len(u), len(self.recorded_names)))
        stepper = self._native_stepper() if feedback is None and self.native else None
        if stepper is not None:   # no per-sample Python needed: the whole trial in one native call
            self._run_native(stepper, u, t0, out)
            return self._trial(u, t0, out)
        plan = self._native_plan(feedback, u)
        if plan is not None:      # a policy the native loop runs itself (F-NOILC's state feedback)
            self._run_native(self._stepper, u, t0, out, plan)
            return self._trial(u, t0, out)
        for n, row in enumerate(self._samples(u, t0, feedback)):
            out[n] = row
        return self._trial(u, t0, out)

    def _trial(self, u: np.ndarray, t0: float, out: np.ndarray) -> Trial:
        columns = getattr(self, "_column_cache", None)
        if columns is None or columns[0] != self.recorded_names:
            columns = self._column_cache = (list(self.recorded_names), *self._columns())
        _, col, measured, controlled = columns
        # The time grid is the same every trial: one read-only array, not a new one per trial.
        key = (len(u), t0)
        time = getattr(self, "_times", {}).get(key)
        if time is None:
            time = self.time_vector(len(u), t0)
            time.flags.writeable = False
            self._times = {key: time}
        return Trial(time=time, inputs=u, measured=out[:, measured], controlled=out[:, controlled],
                     outputs={name: out[:, i] for name, i in col.items()})

    def _columns(self):
        """Where the measured and controlled outputs sit among the recorded ones: a slice (a view of
        the trial's array, no copy) when they are side by side, as they are unless a name repeats."""
        col = {name: i for i, name in enumerate(self.recorded_names)}

        def index(names):
            at = [col[n] for n in names]
            if at and at == list(range(at[0], at[0] + len(at))):
                return slice(at[0], at[0] + len(at))
            return at
        return col, index(self.measured_names), index(self.controlled_names)
