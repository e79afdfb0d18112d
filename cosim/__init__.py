"""cosim: iterative learning control on FMU co-simulation plants."""

__version__ = "0.1.0"
