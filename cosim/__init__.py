"""cosim: iterative learning control on FMU co-simulation plants.

The Python API mirrors the command line:

>>> import cosim
>>> recipe = cosim.load_recipe("recipes/two_mass_heuristic.toml")   # or a dict of the same tables
>>> run = cosim.run(recipe, trials=5, output="runs/demo")
>>> run.metrics[["trial", "e_rms", "z_rms"]]                          # a pandas DataFrame
>>> run.trial(4)                                                      # trial 4's signals
>>> cosim.analyze(recipe)["channels"][0][0]["rho"]    # the report as data
>>> run.plot()                                                        # a matplotlib Figure of its convergence
>>> cosim.compare("runs/a", "runs/b").table                          # final metrics and differing keys
>>> cosim.export(run, "mat")                                          # runs/demo-mat/demo.mat

Manual iterations on a machine (:class:`Session`, ``cosim step``): apply
``session.next_input()``, then ``session.record(measured)``.  Learners: :mod:`cosim.learners`
(``cosim.learners.make(kind, problem, **params)``, ``cosim.learners.register``).

``import cosim`` is light: pandas, SciPy's signal module, fmpy and rerun load only when a function
needs them.
"""

import sys as _sys
import types as _types

from . import api as _api
from .api import Run, Session, Sweep, analyze, compare, export, load_recipe, open_plant, run

__version__ = "0.1.0"

__all__ = ["load_recipe", "run", "sweep", "analyze", "open_plant", "compare", "export", "Run", "Sweep", "Session",
           "learners",
           "__version__"]


def _callable_module(function):
    """The class of a submodule that is also callable as the API function of its name: the package
    attribute ``cosim.sweep`` (``compare``, ``export``) is both, since the import system binds a
    submodule to its package's name."""
    return type("_CallableModule", (_types.ModuleType,), {"__call__": staticmethod(function)})


_CALLABLE = {"sweep": _callable_module(_api.sweep), "compare": _callable_module(_api.compare),
             "export": _callable_module(_api.export)}


def _callable_submodule(name: str):
    def get(self):
        import importlib

        return importlib.import_module(f".{name}", __name__)

    def put(self, module):
        if isinstance(module, _types.ModuleType) and type(module) is _types.ModuleType:
            module.__class__ = _CALLABLE[name]

    return property(get, put, doc=f"``cosim.{name}(...)``: :func:`cosim.api.{name}`; its attributes: the module "
                                  f"cosim.{name}.")


class _Package(_types.ModuleType):
    sweep = _callable_submodule("sweep")
    compare = _callable_submodule("compare")
    export = _callable_submodule("export")


_sys.modules[__name__].__class__ = _Package


def __getattr__(name):
    # cosim.learners imports every built-in learner: only when asked for
    if name == "learners":
        import importlib

        return importlib.import_module(".learners", __name__)
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")
