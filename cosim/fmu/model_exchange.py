"""A model-exchange FMU driven like a co-simulation one: inputs held over each communication step,
states integrated by fmpy's CVode, events handled as FMI 2.0 and 3.0 say, discrete-time inputs set
in event mode.

:class:`ModelExchange` is the shared scheme; :class:`cosim.fmu.fmi2.Fmi2ME` and
:class:`cosim.fmu.fmi3.Fmi3ME` combine it with their version's adapter.  A failure inside one
communication step is a :class:`StepFailed`, which the plant reports like a failed DoStep.
"""

from __future__ import annotations

import ctypes


class StepFailed(RuntimeError):
    """Integrating a model-exchange FMU over one communication step failed (named like a DoStep)."""


class ModelExchange:
    """A model-exchange FMU driven like a co-simulation one (FMI 2.0 and 3.0 share this scheme).

    Per communication step the inputs are held (zero-order hold, as a co-simulation FMU holds them)
    and the continuous states are integrated from t to t + h by fmpy's CVode (SUNDIALS, BDF with a
    dense Newton solver) with relative tolerance ``rtol`` and absolute tolerance ``rtol`` times each
    state's nominal value.  CVode is restarted at every communication point, because the held input
    jumps there (a multistep method must not step across the discontinuity), and after every event.

    Events as the standards have them: event iteration (fmi2NewDiscreteStates / fmi3UpdateDiscreteStates
    until no new discrete states are needed) runs at the end of initialization and in event mode at
    every time event (the FMU's nextEventTime, stepped to exactly), state event (CVode's root finding
    on the event indicators) or step event (fmi2/3CompletedIntegratorStep asking for event mode);
    each event ends with enterContinuousTimeMode and a re-initialized solver (the states may have
    jumped).

    Inputs as the standards have them (FMI 2.0 section 3.2.3, FMI 3.0 section 3.2.1): a continuous-time
    input (``variability="continuous"``) may be set in continuous-time mode, and is, at each
    communication point; a discrete-time input (``variability="discrete"``) changes only at an event
    instant.  So at a communication point where one changes, the FMU enters event mode there, all the
    inputs of the call are set, the discrete states are updated (event iteration) and it returns to
    continuous-time mode; the solver is re-initialized at that point anyway.  A discrete input set to
    the value it already has is not set again (the FMU would refuse it in continuous-time mode), and
    an unchanged one causes no event.  fmpy's ``simulate_fmu`` differs in one respect: it also enters
    event mode at every jump of a continuous input in its input table (a repeated time point); the
    standard does not ask for that, and cosim sets continuous inputs in continuous-time mode."""

    rtol = 1e-10
    max_solver_steps = 100_000   # CVode's internal steps per call (fmpy's default 500 is too few at rtol)
    _MAX_EVENT_ITERATIONS = 1000
    _UPDATE = "fmi2NewDiscreteStates"

    def _init_me(self, md) -> None:
        self.md = md
        self.nx = int(md.numberOfContinuousStates or 0)
        self.nz = int(md.numberOfEventIndicators or 0)
        self._solver = None
        self._next_event = None
        self._continuous_time = False   # after initialization's event iteration, until the next reset
        # value references of the discrete-time inputs (FMI 2.0: a Real's variability; Integer and
        # Boolean inputs are discrete too, but cosim sets only real ones through set_real)
        self._discrete_inputs = frozenset(v.valueReference for v in md.modelVariables
                                          if v.causality == "input" and v.variability == "discrete")
        self._held: dict = {}    # the value each discrete-time input was last set to
        self._plans: dict = {}   # per value-reference array of set_real: where its discrete inputs sit

    def _update(self):
        """One event-iteration round: (needed, terminate, nominals changed, values changed,
        next event time defined, next event time)."""
        return self.fmu.newDiscreteStates()

    def _derivatives(self):
        return self.fmu.getDerivatives

    def _make_checked(self):
        try:
            return self._make()
        except AttributeError as exc:   # fmpy looks each function up in the library
            missing = str(exc).rsplit(":", 1)[-1].strip()
            raise RuntimeError(f"the binary does not export {missing}, which its <ModelExchange> interface "
                               "needs") from None

    def _after_init(self) -> None:
        """Initialization has left the FMU in event mode: iterate, then continuous-time mode."""
        self._events()
        self.fmu.enterContinuousTimeMode()
        self._continuous_time = True

    def reset(self) -> None:
        self._continuous_time = False
        self._held.clear()
        super().reset()

    def _plan(self, vrs, n_values):
        """Where the discrete-time inputs sit in the value-reference array ``vrs``: None when there
        are none, else (their positions, the continuous inputs' value references and a buffer for
        their values).  When ``vrs`` holds FMI 3 arrays (a vr carrying several values) the call
        cannot be split: (positions, None, None), and any change of its values goes through an event
        (event mode takes continuous inputs too)."""
        cached = self._plans.get(id(vrs))
        if cached is not None and cached[0] is vrs:
            return cached[1]
        discrete = [i for i, vr in enumerate(vrs) if vr in self._discrete_inputs]
        if not discrete:
            plan = None
        elif n_values != len(vrs):   # an array's vr carries several values: the call moves as one
            plan = (discrete, None, None)
        else:
            rest = [vrs[i] for i in range(len(vrs)) if i not in discrete]
            plan = (discrete, (ctypes.c_uint * len(rest))(*rest), (ctypes.c_double * len(rest))())
        if len(self._plans) > 64:
            self._plans.clear()
        self._plans[id(vrs)] = (vrs, plan)   # vrs kept: its id cannot be reused while cached
        return plan

    def set_real(self, vrs, values) -> None:
        """Set real inputs: in initialization or event mode as they come; in continuous-time mode the
        continuous ones directly, and a changed discrete-time one through an event at this instant."""
        plan = self._plan(vrs, len(values))
        if plan is None:
            super().set_real(vrs, values)
            return
        discrete, rest_vrs, rest = plan
        if rest_vrs is None:
            now = {("whole", id(vrs)): list(values)}
        else:
            now = {vrs[i]: values[i] for i in discrete}
        if not self._continuous_time:
            super().set_real(vrs, values)
            self._held.update(now)
            return
        if any(not (self._held.get(key, None) == value) for key, value in now.items()):
            self.fmu.enterEventMode()   # a discrete-time input changes: an event at this instant
            super().set_real(vrs, values)
            self._held.update(now)
            self._events()
            self.fmu.enterContinuousTimeMode()
        elif rest_vrs is not None and len(rest_vrs):
            keep = set(discrete)
            rest[:] = [values[i] for i in range(len(vrs)) if i not in keep]
            super().set_real(rest_vrs, rest)

    def _events(self) -> None:
        """Event iteration: new discrete states until the FMU needs no more."""
        for _ in range(self._MAX_EVENT_ITERATIONS):
            needed, terminate, _, _, defined, next_time = self._update()
            if terminate:
                raise StepFailed(f"the FMU asked to terminate the simulation ({self._UPDATE})")
            if not needed:
                self._next_event = next_time if defined else None
                return
        raise StepFailed(f"event iteration did not settle in {self._MAX_EVENT_ITERATIONS} rounds")

    def _event(self) -> None:
        self.fmu.enterEventMode()
        self._events()
        self.fmu.enterContinuousTimeMode()

    def _restart(self, t: float) -> None:
        from fmpy.sundials import CVodeSolver

        if self._solver is None:
            fmu = self.fmu
            self._solver = CVodeSolver(
                nx=self.nx, nz=self.nz, get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates,
                get_dx=self._derivatives(), get_z=fmu.getEventIndicators,
                get_nominals=fmu.getNominalsOfContinuousStates, set_time=fmu.setTime, input=HeldInput(),
                startTime=t, relativeTolerance=self.rtol, maxNumSteps=self.max_solver_steps)
        else:
            self._solver.reset(t)

    @staticmethod
    def _same_time(a: float, b: float) -> bool:
        return abs(a - b) <= 1e-12 * max(1.0, abs(b))

    def do_step(self, t: float, h: float) -> None:
        end = t + h
        try:
            self.fmu.setTime(t)
            if self._next_event is not None and (self._next_event <= t or self._same_time(self._next_event, t)):
                self._event()   # a time event at this communication point (t0 + n*h rounds either way)
            self._restart(t)   # the input set at t starts a new smooth piece
            now = t
            while now < end:
                target = end
                if self._next_event is not None and now < self._next_event < end \
                        and not self._same_time(self._next_event, end):
                    target = self._next_event
                state_event, _, now = self._solver.step(now, target)
                if not state_event and self._same_time(now, target):
                    now = target
                self.fmu.setTime(now)
                step_event, terminate = self.fmu.completedIntegratorStep()
                if terminate:
                    raise StepFailed(f"the FMU asked to terminate the simulation at t = {now:.9g} s")
                time_event = self._next_event is not None and (now >= self._next_event
                                                               or self._same_time(now, self._next_event))
                if state_event or step_event or time_event:
                    self._event()
                    if now < end:
                        self._restart(now)
        except StepFailed:
            raise
        except Exception as exc:
            raise StepFailed(f"integrating the model-exchange FMU with CVode failed: {str(exc).rstrip('.')}") from None


class HeldInput:
    """What fmpy's CVodeSolver calls to apply inputs at time t: nothing, they are held (ZOH)."""

    def apply(self, t) -> None:
        pass
