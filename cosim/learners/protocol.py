"""What a learner is built from (:class:`Problem`, the task and never the plant) and what it offers
(:class:`Learner`), with the per-channel helpers every learner uses."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from ..errors import RecipeError


@dataclass(frozen=True)
class Problem:
    """What a learner is built from: the task, not the plant.

    Attributes
    ----------
    reference : ndarray, shape (N, channels)
        r, the desired output per channel.
    time : ndarray, shape (N,)
    step : float
        Sample time h in seconds.
    ilc_enters : str
        ``"reference"`` (the plant input is r + u_k) or ``"input"`` (the plant input is u_k).
    model : cosim.models.NominalModel, optional
        The recipe's ``[model]``, for learners that need a nominal model.
    """

    reference: np.ndarray
    time: np.ndarray
    step: float
    ilc_enters: str = "reference"
    model: object = None     # a cosim.models.NominalModel, when the recipe has a [model]

    def require_model(self, learner: str, jacobian: bool = False):
        """The [model]; ``jacobian``: the learner uses only the H v / H' w interface, which an FMU model
        (cosim.fmu_model) offers too — every other learner needs a linear one."""
        if self.model is None:
            raise RecipeError(f"[learner] {learner}: this learner needs a nominal model: add a [model] table "
                              "(kind = \"tf\", \"zpk\", \"arx\" or \"impulse\"" + (", or \"fmu\")" if jacobian
                                                                                  else ")"))
        if not jacobian and getattr(self.model, "kind", "linear") != "linear":
            raise RecipeError(f"[learner] {learner}: [model] kind = \"fmu\" serves the gradient, gauss_newton and "
                              "basis learners only: expected a linear model (kind = \"tf\", \"zpk\", \"arx\" or "
                              "\"impulse\") for this one")
        return self.model

    @property
    def n_samples(self) -> int:
        return self.reference.shape[0]

    @property
    def n_channels(self) -> int:
        return self.reference.shape[1]


@runtime_checkable
class Learner(Protocol):
    name: ClassVar[str]

    def initial_input(self) -> np.ndarray: ...

    def update(self, k: int, u: np.ndarray, e: np.ndarray, trial) -> np.ndarray: ...


class Stateless:
    """For a learner whose update follows from (k, u_k, e_k, trial) and its recipe alone: nothing is
    carried from one trial to the next, so its :meth:`state` is empty."""

    def state(self) -> dict:
        return {}

    def restore(self, state: dict) -> None:
        if state:
            raise ValueError(f"learner {self.name}: keeps no state between trials but was given {sorted(state)}")


def optional_state(**arrays) -> dict:
    """``arrays`` without the entries that are None (not yet set): a state holds arrays and numbers only."""
    return {key: np.array(value) for key, value in arrays.items() if value is not None}


def per_channel(value, n_channels: int, what: str) -> list:
    """A scalar for every channel, or a list with one entry per channel."""
    if isinstance(value, tuple):
        if len(value) != n_channels:
            raise RecipeError(f"{what}: expected one value per channel ({n_channels}) but found {len(value)}")
        return list(value)
    return [value] * n_channels


def initial_input(problem: Problem, u0: str) -> np.ndarray:
    """u_0: zero, or the reference itself (Butcher et al.: u_0 = y_d when u_k is the plant input)."""
    if u0 == "reference":
        return problem.reference.copy()
    return np.zeros_like(problem.reference)
