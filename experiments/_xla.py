"""XLA flags the command-line entry points set by default (before JAX starts its backend).

`python -m experiments.<anything>` imports this package first, so `apply_defaults()` runs
before any JAX backend exists. Each flag keeps the computation the same (it only picks which
library runs an op) and is a measured gain on this project's CPU (docs/benchmarks.md):

  --xla_cpu_experimental_ynn_fusion_type=-individual_dot
      Stand-alone matrix products run on XLA:CPU's Eigen GEMM instead of YNNPACK's: on the
      880-channel convolutions' forward shapes 253 and 217 against 164 and 154 GFLOP/s (the
      weight-gradient shape 240 against 256); the paper_w16 step 15.6 -> 14.9 s. The other
      YNNPACK fusions (element-wise, reductions) stay. CPU-only; other backends ignore it.

A flag the user already set in XLA_FLAGS (any value) is left alone; UNIINTER_XLA_DEFAULTS=0
turns the defaults off. Code that imports `uniinter_jax` as a library is not affected (the
library never touches XLA_FLAGS); pass the same flags yourself to get the same speed.
"""
from __future__ import annotations

import os

CPU_DEFAULT_FLAGS = ("--xla_cpu_experimental_ynn_fusion_type=-individual_dot",)
OPT_OUT = "UNIINTER_XLA_DEFAULTS"


def apply_defaults(environ=None) -> str:
  """Append `CPU_DEFAULT_FLAGS` to environ['XLA_FLAGS'] (default os.environ) unless each is
  already named there or environ[OPT_OUT] == '0'. Returns the resulting XLA_FLAGS."""
  environ = os.environ if environ is None else environ
  flags = environ.get("XLA_FLAGS", "")
  if environ.get(OPT_OUT, "1").strip() == "0":
    return flags
  for flag in CPU_DEFAULT_FLAGS:
    if flag.split("=", 1)[0] not in flags:
      flags = f"{flags} {flag}".strip()
  environ["XLA_FLAGS"] = flags
  return flags
