"""Model-inverse ILC: Norrlöf & Gunnarsson's Algorithm 2."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

import numpy as np

from .operators import LearningOperator, q_filter, q_response
from .protocol import Problem, Stateless, initial_input
from .registry import register


@register
class Inverse(Stateless):
    """Model-inverse ILC, Algorithm 2 of Norrlöf & Gunnarsson (2002).

    Update law, per channel::

        u_{k+1} = Q(q) ( u_k + (1 - h_b) T^-1(q) e_k ),     L = T^-1 (1 - H_B),  H_B = h_b

    with T the nominal model of the ``[model]`` table and Q = 1 or a zero-phase Butterworth
    low-pass.  ``h_b = 0`` is the paper's aggressive design (one-step convergence on an exact model).

    The inverse is the stable one (cosim.filters.stable_inverse): the model's delay d becomes a lead
    q^d, zeros inside the unit circle are inverted causally and zeros outside anti-causally (run
    backwards in time), so non-minimum-phase models work; an improper inverse is just that lead.
    Index convention: sample t of u_{k+1} uses e_k from t + d on; the last d samples count as zero.

    Convergence: stable iff rho(Q (I - (1 - h_b) T^-1 T_u)) < 1; monotone if
    |1 - (1 - h_b) T_u(e^{iw}) / T(e^{iw})| < |Q(e^{iw})|^-1 for all w — with an exact model
    |h_b| < 1 suffices, model error Delta needs |1 - (1 - h_b)(1 + Delta)| < 1/|Q|.
    """

    name: typing.ClassVar[str] = "inverse"

    @dataclass(frozen=True)
    class Params:
        h_b: float = field(default=0.0, metadata={"doc": "H_B, the error fraction left per iteration", "ge": 0.0,
                                                  "lt": 1.0})
        q_cutoff: float | None = field(default=None, metadata={
            "doc": "cut-off of Qbar as a fraction of Nyquist; absent: Q = 1", "gt": 0.0, "lt": 1.0})
        q_order: int = field(default=2, metadata={"doc": "order of the Butterworth Qbar", "ge": 1, "le": 12})
        u0: typing.Literal["zero", "reference"] = field(default="zero", metadata={"doc": "first input u_0"})

    def __init__(self, problem: Problem, params: Params):
        self.problem, self.params = problem, params
        self.L = LearningOperator(problem, "inverse", 1.0 - params.h_b, 0, self.name)

    def initial_input(self) -> np.ndarray:
        return initial_input(self.problem, self.params.u0)

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial=None) -> np.ndarray:
        return q_filter(u + self.L(e), self.params.q_cutoff, self.params.q_order)

    def frequency_response(self, ch: int, w: np.ndarray):
        return q_response(self.params.q_cutoff, self.params.q_order, w), self.L.frequency_response(ch, w)
