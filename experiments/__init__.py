"""Command-line entry points (train, sample, evaluate, probe, benchmark, ...).

Importing the package as `python -m experiments.<module>` first re-executes the process once with
transparent huge pages for glibc's heap where the machine supports them (`experiments._glibc`),
then sets the default XLA flags of `experiments._xla` (before JAX starts). Imported any other way
(pytest, a script), only the XLA flags are set.
"""
from experiments import _glibc, _xla

_glibc.reexec_with_huge_pages()
_xla.apply_defaults()
