"""A model-exchange FMU driven like a co-simulation one: inputs held over each communication step,
states integrated by fmpy's CVode, events handled as FMI 2.0 and 3.0 say.

:class:`ModelExchange` is the shared scheme; :class:`cosim.fmu.fmi2.Fmi2ME` and
:class:`cosim.fmu.fmi3.Fmi3ME` combine it with their version's adapter.  A failure inside one
communication step is a :class:`StepFailed`, which the plant reports like a failed DoStep.
"""

from __future__ import annotations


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
    jumped)."""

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
