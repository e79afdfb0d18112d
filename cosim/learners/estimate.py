"""Estimate-based (observer-based) ILC: Wallén, Norrlöf & Gunnarsson (2009), cases A-D."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from ..errors import CosimError, RecipeError
from .operators import LearningOperator, q_filter, q_response
from .protocol import Problem, initial_input, optional_state
from .registry import register


@register
class Estimate:
    """ILC on an estimate of the controlled variable, Wallén, Norrlöf & Gunnarsson (2009), eqs. (10)-(17).

    Update law (one channel; the nominal model is the two-mass joint under its PD controller F,
    cosim.models.two_mass_closed_loop with the ``nominal`` overrides)::

        u_{k+1} = Q(q) ( u_k + L(q) eps_k ),    eps_k = r - zhat_k,
        zhat_k  = F_r(q) r + F_u(q) u_k + F_y(q) y_k                                        (10)

    and the estimate by ``case``:

    - ``"A"``: zhat = y (F_r = F_u = 0, F_y = 1): the measured motor angle, the dynamics to the arm
      neglected.
    - ``"B"``: zhat = T_yz(q) y (F_y = T_yz): the nominal z = r_g (d s + k)/(J_a s² + d s + k) y,
      discretized by a first-order hold (``t_yz``): y is a smooth continuous signal and there is
      no exact discrete relation (the paper's Appendix); the triangle hold takes it piecewise
      linear between samples (error O(h²), no lag), a ZOH would add half a sample of lag.
    - ``"C"``: zhat = M xhat from the observer (12) of the nominal joint, driven by the measured
      torque ū (output ``torque_output``) and corrected by both the motor angle y and the arm
      accelerometer z'' (output ``acceleration_output``), predictor form::

          xhat(t+h) = A xhat(t) + B ū_k(t) + K (m_k(t) - C xhat(t)),   m = (y, z''),  zhat = M xhat

      started at rest.  K is the stationary Kalman gain (``observer = "kalman"``) for a torque
      disturbance on the motor (``sigma_torque``) and one on the arm (``sigma_arm``), both white and
      held over a sample, and white measurement noise ``sigma_y`` on y and ``sigma_acc`` on z''; or
      (``"poles"``) K places the observer's poles at exp(s h), s the 4th-order Butterworth pattern
      of radius 2 pi ``observer_bandwidth``.  The sigmas are design knobs more than noise levels:
      with an exact model every stable K gives zhat = z, with model error K decides how much of it
      reaches zhat.  z'' weighs every modelling error by w², so trusting the accelerometer much
      (small ``sigma_acc``) makes zhat deviate from the nominal T_uz at high frequency and, with
      Q = 1, the ILC diverge: with the nominal k 10 % low, sigma_acc = 0.01 gives
      max |1 - L T_u,zhat| = 6.3 near 300 Hz (diverging in 8 trials), the default 10 gives 0.46
      (J_a 10 % high: 4.6 at sigma_acc = 1, 0.13 at 10).  The price: at the default the
      accelerometer carries under 1 % of zhat at 10 Hz (40 % at sigma_acc = 1), so the default
      observer leans on ū and y; trusting z'' more calls for a Q filter.  With ū = F (r + u - y) this is (10) with
      F_r = F_u = F_ū F and F_y = F_ȳ - F_ū F (eq. 14), F_ȳ now the pair (y, z'') -> zhat.
    - ``"D"``: zhat = z, the controlled variable itself (only a simulation has it).

    L is ``"inverse"``: kappa times the stable inverse of the nominal closed loop from the ILC
    input to the estimated quantity (T_uy for A, T_uz for B, C and D), or ``"lead"``: kappa q^delta.
    Q = 1 (``q_cutoff`` absent) or the zero-phase Butterworth of the other learners.

    The estimate is formed from the trial's own signals (``trial.measured``, ``trial.controlled``,
    ``trial.outputs``), not from the loop's e_k; called without a trial cases A and B take
    y = r - e_k (C and D need the trial).  zhat is linear in those signals and starts at rest:
    :meth:`estimate_inputs` names them and :meth:`estimate_from` applies the estimate to given ones,
    so ``cosim analyze`` forms M below from the FMU's impulse responses of them, and checks its
    structured Q and Q L against this update on a synthetic trial.

    Index conventions: zhat_k(t) is the estimate at sample t of trial k; sample t of u_{k+1}
    learns from eps_k(t + 1) on for the inverse (T_uy and T_uz have one sample of delay) and from
    eps_k(t + delta) for the lead; samples past the trial's end count as zero, so the last sample of
    u, which reaches no output within the trial, is never learned with a lead.

    Convergence (Lemma 1): u_{k+1} = H u_k + H_r r with
    H = Q (I - L (F_u + F_y T_uy^0)) = Q (I - L M), H_r = Q L (I - (F_r + F_y T_ry^0)); M the map
    from u to zhat: T_uy^0 (A), T_yz T_uy^0 (B), the observer on the loop's (ū, y, z'') (C), T_uz^0
    (D) (:meth:`nominal_estimate` on the nominal model).  Stable iff rho(H) < 1 (Theorem 2) —
    computed on the samples of u that reach the output (the last one does not), and monotone in u
    if sigma_max(H) < 1 (Theorem 4).  Then u_k -> u_inf = (I - H)^-1 H_r r (eq. 27).  A zero z of
    M outside the unit circle (at 1 ms T_uz has a sampling zero at -4.59, T_yz T_uy one at -1.36)
    blocks the input u(t) ~ z^t: it reaches zhat only through the trial's start (|z|^-N), and H
    keeps it (eigenvalue 1), as it keeps the last sample; ``cosim analyze`` computes rho and sigma
    on the rest.
    Asymptotic controlled error with Q = 1 (Table I, T^0 the true system):

    - A: e_inf = (1 - T_yz^0) r
    - B: e_inf = (1 - T_yz^0 T_yz^-1) r          (0 with an exact nominal T_yz)
    - C: e_inf = (1 - T_yz^0 T_ūy^0 / (F_ū + F_ȳ T_ūy^0)) r   (eq. 33; 0 for an exact observer model)
    - D: e_inf = 0
    """

    name: typing.ClassVar[str] = "estimate"

    @dataclass(frozen=True)
    class Params:
        case: typing.Literal["A", "B", "C", "D"] = field(default="A", metadata={
            "doc": "estimate of z: A y, B T_yz y, C observer on (ū, y, z''), D z itself"})
        l: typing.Literal["inverse", "lead"] = field(default="inverse", metadata={
            "doc": "L: 'inverse' (kappa x stable inverse of the nominal T_uy (A) or T_uz (B-D)) or "
                   "'lead' (kappa q^delta)"})
        kappa: float = field(default=1.0, metadata={"doc": "gain of L"})
        delta: int = field(default=1, metadata={"doc": "lead of L = kappa q^delta, samples", "ge": 0, "le": 10**8})
        q_cutoff: float | None = field(default=None, metadata={
            "doc": "cut-off of Qbar as a fraction of Nyquist; absent: Q = 1", "gt": 0.0, "lt": 1.0})
        q_order: int = field(default=2, metadata={"doc": "order of the Butterworth Qbar", "ge": 1, "le": 12})
        nominal: dict[str, float] = field(default_factory=dict, metadata={
            "doc": "overrides of the nominal two-mass model (J_m, J_a, k, d, f_m, k_u, r_g, K_p, K_d, T_f, Ts), "
                   "e.g. { k = 450.0 } for a model error; absent: the plant's defaults"})
        t_yz: typing.Literal["foh", "zoh", "tustin"] = field(default="foh", metadata={
            "doc": "case B: discretization of T_yz(s)"})
        observer: typing.Literal["kalman", "poles"] = field(default="kalman", metadata={
            "doc": "case C: observer gain, stationary Kalman or pole placement"})
        sigma_torque: float = field(default=0.1, metadata={
            "unit": "N m", "doc": "case C, Kalman: torque disturbance on the motor, per sample", "ge": 0.0})
        sigma_arm: float = field(default=0.1, metadata={
            "unit": "N m", "doc": "case C, Kalman: torque disturbance on the arm, per sample", "ge": 0.0})
        sigma_y: float = field(default=1e-5, metadata={
            "unit": "rad", "doc": "case C, Kalman: noise of the motor angle y", "gt": 0.0})
        sigma_acc: float = field(default=10.0, metadata={
            "unit": "rad/s2", "doc": "case C, Kalman: noise of the arm acceleration z''", "gt": 0.0})
        observer_bandwidth: float = field(default=50.0, metadata={
            "unit": "Hz", "doc": "case C, poles: radius of the Butterworth observer poles", "gt": 0.0})
        torque_output: str = field(default="motor_torque", metadata={"doc": "case C: the FMU output ū"})
        acceleration_output: str = field(default="arm_acceleration", metadata={
            "doc": "case C: the FMU output z''"})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})

    def __init__(self, problem: Problem, params: Params):
        from ..models import NominalModel, two_mass_closed_loop

        self.problem, self.params = problem, params
        if problem.n_channels != 1:
            raise RecipeError(f"[learner] {self.name}: the two-mass nominal model has one channel but the trial "
                              f"has {problem.n_channels}")
        if problem.ilc_enters != "reference":
            raise RecipeError(f"[learner] {self.name}: the nominal closed loop takes u added to r: expected "
                              f"[plant] ilc_enters = \"reference\" but was \"{problem.ilc_enters}\"")
        try:
            with np.errstate(all="ignore"):
                self.model = two_mass_closed_loop(params.nominal, dt=problem.step)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise RecipeError(f"[learner] {self.name} nominal: {exc}") from None
        self.T_yz = self.model.T_yz(params.t_yz) if params.case == "B" else None
        if params.case == "C":
            try:
                self.K = self.observer_gain()
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
                keys = "sigma_torque, sigma_arm, sigma_y, sigma_acc" if params.observer == "kalman" else \
                    "observer_bandwidth"
                raise RecipeError(f"[learner] {self.name} case C: the {params.observer} observer cannot be designed "
                                  f"for this nominal model and {keys}: {exc}") from None
            if not np.isfinite(self.K).all():
                raise RecipeError(f"[learner] {self.name} case C: the {params.observer} observer gain is not finite: "
                                  "expected finite nominal values and observer keys")
        target = self.model.T_uy if params.case == "A" else self.model.T_uz
        own = Problem(reference=problem.reference, time=problem.time, step=problem.step,
                      ilc_enters=problem.ilc_enters, model=NominalModel((target,), source="two_mass"))
        self.L = LearningOperator(own, params.l, params.kappa, params.delta, self.name)

    # --- the estimate ---------------------------------------------------------------------------

    def observer_gain(self) -> np.ndarray:
        """K of the predictor (12), shape (4, 2) for the measurements (y, z'')."""
        import control as ct
        from scipy.linalg import solve_discrete_are

        p, plant = self.params, self.model.plant
        A = np.asarray(plant.A, float)
        C = np.asarray(plant.C, float)[[0, 2]]          # y and z''
        if p.observer == "poles":
            w = 2 * np.pi * p.observer_bandwidth
            s = w * np.exp(1j * np.pi * np.array([5, 7]) / 8)         # 4th-order Butterworth, upper half
            poles = np.exp(np.concatenate([s, s.conj()]) * self.model.dt)
            return np.asarray(ct.place(A.T, C.T, poles), float).T
        G = np.asarray(ct.c2d(self.model.plant_continuous, self.model.dt, "zoh").B, float)   # (ū, τ_a) held
        G = G * np.array([1.0 / self.model.params["k_u"], 1.0])                              # ū in N m
        W = G @ np.diag([p.sigma_torque**2, p.sigma_arm**2]) @ G.T
        V = np.diag([p.sigma_y**2, p.sigma_acc**2])
        P = solve_discrete_are(A.T, C.T, W, V)
        return A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + V)

    def _output(self, trial, name: str) -> np.ndarray:
        outputs = getattr(trial, "outputs", None) or {}
        if name not in outputs:
            raise CosimError(f"[learner] {self.name} case {self.params.case}: expected the plant output "
                             f"'{name}' but the trial has {', '.join(sorted(outputs)) or 'none'}")
        return np.asarray(outputs[name], dtype=float)

    def estimate(self, trial, y: np.ndarray | None = None) -> np.ndarray:
        """zhat_k of one trial, shape (N,); cases A and B need only y (given, or the trial's measured)."""
        case = self.params.case
        if case == "D":
            return np.asarray(trial.controlled, float)[:, 0]
        if y is None:
            y = np.asarray(trial.measured, float)[:, 0]
        if case == "A":
            return y
        if case == "B":
            return self.T_yz.apply(y)
        u_bar = self._output(trial, self.params.torque_output)
        m = np.column_stack([y, self._output(trial, self.params.acceleration_output)])
        plant = self.model.plant
        A, B = np.asarray(plant.A, float), np.asarray(plant.B, float)[:, 0]
        C, M = np.asarray(plant.C, float)[[0, 2]], np.asarray(plant.C, float)[1]
        F, K = A - self.K @ C, self.K
        x = np.zeros(A.shape[0])
        zhat = np.empty(len(y))
        for n in range(len(y)):
            zhat[n] = M @ x
            x = F @ x + B * u_bar[n] + K @ m[n]
        return zhat

    # --- the estimate as a linear map (cosim analyze) --------------------------------------------

    def estimate_inputs(self) -> tuple[str, ...]:
        """The trial signals zhat is formed from, as :meth:`estimate_from` takes them: ``"measured"``
        (y), ``"controlled"`` (z) or an FMU output by its name (ū ``torque_output``, z''
        ``acceleration_output``)."""
        case = self.params.case
        if case in ("A", "B"):
            return ("measured",)
        if case == "D":
            return ("controlled",)
        return ("measured", self.params.torque_output, self.params.acceleration_output)

    def estimate_from(self, signals: dict) -> np.ndarray:
        """zhat, shape (N,), of a trial whose :meth:`estimate_inputs` are ``signals`` (name -> (N,)).

        zhat is linear in them and starts at rest (F_r = 0 here: ū is measured, not formed from r),
        so given each signal's response to a unit impulse in u it returns the response of zhat:
        the Markov parameters of the map M from u to zhat that Lemma 1's H = Q (I - L M) takes."""
        from ..fmu.trial import Trial

        first = np.asarray(next(iter(signals.values())), dtype=float)
        n = len(first)

        def column(key):
            return np.asarray(signals[key], dtype=float).reshape(n, 1) if key in signals else np.zeros((n, 1))

        outputs = {k: np.asarray(v, dtype=float) for k, v in signals.items() if k not in ("measured", "controlled")}
        trial = Trial(time=np.arange(n) * self.problem.step, inputs=np.zeros((n, 1)), measured=column("measured"),
                      controlled=column("controlled"), outputs=outputs)
        return self.estimate(trial)

    def nominal_output(self, signal: str) -> str:
        """One of :meth:`estimate_inputs` as an output of the nominal closed loop (``TwoMassLoop.OUTPUTS``)."""
        if signal == "measured":
            return "y"
        if signal == "controlled":
            return "z"
        return "u_bar" if signal == self.params.torque_output else "z_ddot"

    def nominal_estimate(self):
        """The nominal closed loop from u (added to r) to zhat, a cosim.models.SisoModel: M = F_u + F_y T_uy
        of Lemma 1 on the nominal model — T_uy (A), T_yz T_uy (B), the observer on the loop's (ū, y, z'')
        (C), T_uz (D).  Its Markov parameters equal :meth:`estimate_from` of the nominal loop's."""
        from ..models import SisoModel

        case, cl = self.params.case, self.model.closed_loop
        if case == "A":
            return self.model.T_uy
        if case == "D":
            return self.model.T_uz
        A_cl, B_cl = np.asarray(cl.A, float), np.asarray(cl.B, float)[:, 0]
        C_cl, D_cl = np.asarray(cl.C, float), np.asarray(cl.D, float)[:, 0]
        rows = {name: i for i, name in enumerate(self.model.OUTPUTS)}
        if case == "B":       # x_t(n+1) = A_t x_t + B_t y(n), zhat = C_t x_t + D_t y
            t = self.T_yz
            At, Bt, Ct, Dt = np.atleast_2d(t.A), np.atleast_1d(t.B), np.atleast_1d(t.C), float(t.D)
            c_y, d_y = C_cl[rows["y"]], D_cl[rows["y"]]
            top = np.hstack([A_cl, np.zeros((len(A_cl), len(At)))])
            bottom = np.hstack([np.outer(Bt, c_y), At])
            return SisoModel(A=np.vstack([top, bottom]), B=np.concatenate([B_cl, Bt * d_y]),
                             C=np.concatenate([Dt * c_y, Ct]), D=Dt * d_y, dt=self.model.dt)
        plant = self.model.plant           # the observer (12): x(n+1) = F x + B ū(n) + K m(n), zhat = M x
        A, B = np.asarray(plant.A, float), np.asarray(plant.B, float)[:, 0]
        C, M = np.asarray(plant.C, float)[[0, 2]], np.asarray(plant.C, float)[1]
        F = A - self.K @ C
        c_u, d_u = C_cl[rows["u_bar"]], D_cl[rows["u_bar"]]
        c_m, d_m = C_cl[[rows["y"], rows["z_ddot"]]], D_cl[[rows["y"], rows["z_ddot"]]]
        top = np.hstack([A_cl, np.zeros((len(A_cl), len(A)))])
        bottom = np.hstack([np.outer(B, c_u) + self.K @ c_m, F])
        return SisoModel(A=np.vstack([top, bottom]), B=np.concatenate([B_cl, B * d_u + self.K @ d_m]),
                         C=np.concatenate([np.zeros(len(A_cl)), M]), D=0.0, dt=self.model.dt)

    def frequency_response(self, ch: int, w: np.ndarray):
        """Q(e^{iw}) (zero-phase: |Qbar|^2) and L(e^{iw}): condition (11) is sup |Q| |1 - L M| with M the
        map from u to zhat (:meth:`nominal_estimate` on the model, the plant's measured one otherwise)."""
        return q_response(self.params.q_cutoff, self.params.q_order, w), self.L.frequency_response(ch, w)

    # --- the protocol ---------------------------------------------------------------------------

    def initial_input(self) -> np.ndarray:
        return initial_input(self.problem, self.params.u0)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        r = self.problem.reference
        if trial is None:          # no trial (cosim analyze probes the update): y = r - e, cases A and B only
            if self.params.case not in ("A", "B"):
                raise CosimError(f"[learner] {self.name} case {self.params.case}: needs the trial's signals "
                                 "(ū, z'' or z), not only e = r - y; only cases A and B work from e alone")
            zhat = self.estimate(None, y=(r - e)[:, 0])
        else:
            zhat = self.estimate(trial)
        eps = r - zhat[:, None]
        self.last_epsilon = eps
        return q_filter(u + self.L(eps), self.params.q_cutoff, self.params.q_order)

    def state(self) -> dict:
        """The last update's estimated error (kept for inspection; the update itself needs nothing)."""
        return optional_state(last_epsilon=getattr(self, "last_epsilon", None))

    def restore(self, state: dict) -> None:
        if "last_epsilon" in state:
            self.last_epsilon = np.array(state["last_epsilon"], dtype=float)
