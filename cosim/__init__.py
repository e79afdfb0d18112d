"""cosim: iterative learning control on FMU co-simulation plants.

The Python API mirrors the command line:

>>> import cosim
>>> recipe = cosim.load_recipe("recipes/two_mass_heuristic.toml")   # or a dict of the same tables
>>> run = cosim.run(recipe, trials=5, output="runs/demo")
>>> run.metrics[["trial", "e_rms", "z_rms"]]                          # a pandas DataFrame
>>> run.trial(4)                                                      # trial 4's signals
>>> cosim.analyze(recipe)["channels"][0][0]["rho"]    # the report as data

Manual iterations on a machine (:class:`Session`, ``cosim step``): apply
``session.next_input()``, then ``session.record(measured)``.  Learners: :mod:`cosim.learners`
(``cosim.learners.make(kind, problem, **params)``, ``cosim.learners.register``).

``import cosim`` is light: pandas, SciPy's signal module, fmpy and rerun load only when a function
needs them.
"""

import sys as _sys
import types as _types

from . import api as _api
from .api import Run, Session, Sweep, analyze, load_recipe, open_plant, run

__version__ = "0.1.0"

__all__ = ["load_recipe", "run", "sweep", "analyze", "open_plant", "Run", "Sweep", "Session", "learners",
           "__version__"]


class _CallableModule(_types.ModuleType):
    """The submodule :mod:`cosim.sweep`, callable as the function :func:`cosim.api.sweep`: the package
    attribute ``cosim.sweep`` is both (the import system binds a submodule to its package's name)."""

    __call__ = staticmethod(_api.sweep)


class _Package(_types.ModuleType):
    @property
    def sweep(self):
        """``cosim.sweep(recipe, ...)``: :func:`cosim.api.sweep`; its attributes: the module cosim.sweep."""
        import importlib

        return importlib.import_module(".sweep", __name__)

    @sweep.setter
    def sweep(self, module):
        if isinstance(module, _types.ModuleType) and type(module) is _types.ModuleType:
            module.__class__ = _CallableModule


_sys.modules[__name__].__class__ = _Package


def __getattr__(name):
    # cosim.learners imports every built-in learner: only when asked for
    if name == "learners":
        import importlib

        return importlib.import_module(".learners", __name__)
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")
