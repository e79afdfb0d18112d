"""The learner registry: a built-in learner's module is imported (and registers its classes) when its
name is first asked for, plug-ins register through the entry-point group ``cosim.learners`` (read
when a name is not a built-in one, or when all are listed); an unknown name gets a "did you mean".

A run imports only its own learner: every module of them costs start-up time, and a plug-in scan
reads the metadata of every installed distribution.  A plug-in cannot take a built-in's name.
"""

from __future__ import annotations

import importlib

from ..errors import RecipeError, did_you_mean
from .protocol import Problem

#: Each built-in learner's name and the module of cosim.learners that defines it.
BUILT_IN = {"basis": "basis", "constrained": "constrained", "decreasing_gain": "stochastic", "estimate": "estimate",
            "filtered": "stochastic", "fnoilc": "norm_optimal", "forgetting": "stochastic", "gauss_newton": "gradient",
            "gradient": "gradient", "heuristic": "heuristic", "inverse": "inverse", "model_free": "model_free",
            "noilc": "quadratic", "quadratic": "quadratic"}

_REGISTRY: dict[str, type] = {}
_entry_points_loaded = False


def register(cls: type) -> type:
    """Register a learner class under ``cls.name`` (usable as a decorator).

    Parameters
    ----------
    cls : type
        A class with ``name`` (its recipe ``kind``), ``Params`` (a frozen dataclass of its keys),
        ``__init__(problem, params)``, ``initial_input()`` and ``update(k, u, e, trial)``.

    Returns
    -------
    type
        ``cls`` itself.
    """
    for attr in ("name", "Params", "initial_input", "update"):
        if not hasattr(cls, attr):
            raise TypeError(f"learner {cls.__qualname__} lacks '{attr}'")
    _REGISTRY[cls.name] = cls
    return cls


def _built_in(name: str) -> type | None:
    module = BUILT_IN.get(name)
    if module is None:
        return None
    if name not in _REGISTRY:
        importlib.import_module(f"{__package__}.{module}")    # registers its classes
    return _REGISTRY.get(name)


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    from importlib import metadata

    for ep in metadata.entry_points(group="cosim.learners"):
        try:
            cls = ep.load()
            if getattr(cls, "name", None) in BUILT_IN:
                raise TypeError(f"'{cls.name}' is a built-in learner's name")
            register(cls)
        except Exception as exc:  # a broken plug-in must not take the built-in learners down
            import warnings

            warnings.warn(f"cosim: learner plug-in '{ep.name}' failed to load: {exc}", stacklevel=2)


def registered_learners() -> list[str]:
    """The names of every registered learner (built-in and plug-ins), sorted."""
    for name in BUILT_IN:
        _built_in(name)
    _load_entry_points()
    return sorted(_REGISTRY)


def learner_class(name: str, where: str = "learner") -> type:
    """The learner class registered as ``name``; a close name gets a "did you mean"."""
    cls = _REGISTRY.get(name) or _built_in(name)
    if cls is not None:
        return cls
    _load_entry_points()
    if name not in _REGISTRY:
        known = registered_learners()
        raise RecipeError(f"{where}: unknown learner '{name}'{did_you_mean(name, known)}; "
                          f"registered learners are: {', '.join(known)}")
    return _REGISTRY[name]


def make(kind: str, problem: Problem, **params):
    """Build the learner registered as ``kind`` for ``problem``, its parameters checked as recipe keys.

    Parameters
    ----------
    kind : str
        A registered learner's name (a recipe's ``[learner] kind``): see :func:`registered_learners`.
    problem : Problem
        The task: reference (N, channels), time (N,), sample time, where the ILC signal enters and
        the nominal model, if the learner needs one.
    **params
        The learner's keys, as in the recipe's ``[learner]`` table (e.g. ``kappa=1.0, delta=10``);
        missing ones take their defaults.

    Returns
    -------
    Learner
        With ``initial_input() -> u_0`` and ``update(k, u_k, e_k, trial) -> u_{k+1}``, arrays of
        shape (N, channels).

    Raises
    ------
    cosim.errors.RecipeError
        An unknown kind or key (with "did you mean"), or a value of the wrong type or range.
    """
    from ..tables import parse_table

    cls = learner_class(kind, where="learner kind")
    checked = parse_table(cls.Params, dict(params), f"learner '{kind}'")
    return cls(problem, checked)
