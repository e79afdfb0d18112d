"""Learners: the ILC update laws, behind one small protocol and a registry.

A learner class has

- ``name``: its registered name, the recipe's ``[learner] kind``;
- ``Params``: a frozen dataclass whose fields are its recipe keys (checked by cosim.recipe);
- ``__init__(problem, params)``: built from the :class:`Problem`, never from the plant;
- ``initial_input() -> u_0`` and ``update(k, u_k, e_k, trial) -> u_{k+1}``, arrays ``(N, channels)``;
- optionally ``in_trial(k, u_k) -> policy``: a learner that acts inside the trial (F-NOILC's state
  feedback) returns an object with ``input(t) -> u(t)`` (one row, called before sample t is read)
  and ``observe(t, y(t))``; the loop then runs the plant sample by sample through it;
- optionally ``trial_role(k) -> str``: a learner whose iteration runs experiments besides its current
  input (``model_free``: the mean input, then the mean perturbed by the reversed error) says what
  trial k is, ``"current"`` for a trial of its current input.  ``update(k, ...)`` then returns the
  input of trial k + 1 whatever its role (an experiment, or u_{j+1} after the iteration's last one),
  and every experiment is a trial of the run: numbered, written, logged, counted in --trials.  The
  metrics gain ``is_current_input`` and ``iteration``; the divergence and tolerance checks judge only
  the current-input trials.  ``cosim run --resume`` replays ``update`` over the stored trials in
  order, so the role must follow from k (or the trials) alone;
- optionally ``state() -> dict`` and ``restore(state)``: what the learner carries from one trial to
  the next, as a dict of NumPy arrays and numbers (no other objects: ``cosim step`` stores it as
  ``learner_state.npz``, read back without pickle), and the inverse, on a learner freshly built from
  the same recipe.  A learner restored from the state after trial k must continue exactly as the
  one that learned from trials 0..k itself (tests/test_learner_state.py checks every built-in one
  to 1e-12); one whose update depends on (k, u_k, e_k, trial) alone returns ``{}``
  (:class:`cosim.learners.protocol.Stateless`).  A learner without the pair is replayed over the
  stored trials instead;
- optionally ``analysis_equivalent(g, T_freq) -> (learner, note)``: a linear learner that
  ``cosim analyze`` studies in its place against the system of Markov parameters ``g``, and a note
  saying so (``constrained``: its unconstrained QP; ``model_free``: the gradient step it estimates).

Third-party learners register through the entry-point group ``cosim.learners`` (each entry point
names a learner class), or by calling :func:`register` before the run.
"""

from __future__ import annotations

from .operators import LearningOperator, q_filter, q_response
from .protocol import Learner, Problem, initial_input, per_channel
from .registry import learner_class, make, register, registered_learners

__all__ = ["Learner", "LearningOperator", "Problem", "initial_input", "learner_class", "make", "per_channel",
           "q_filter", "q_response", "register", "registered_learners"]
