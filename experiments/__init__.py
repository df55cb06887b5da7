"""Command-line entry points (train, sample, evaluate, probe, benchmark, ...).

Importing the package sets the default XLA flags of `experiments._xla` (before JAX starts).
"""
from experiments import _xla

_xla.apply_defaults()
