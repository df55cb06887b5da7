"""Benchmarks: `python -m experiments.benchmark <suite> [flags]`.

Suites (each prints ratios against a reference measured in the same run):
  ops    UIV construction, Gaussian heatmap targets and decoding (issue 2).
  model  denoiser parameters, FLOPs, forward / forward+backward time and memory (issue 3).
  train  training samples/s and peak memory for tiny and small (issue 5).
  data   the host pipeline's samples/s next to training samples/s (issue 4).
  step   paper_w16 full training step, faithful vs optimised, and DDIM (issue 8).
  gpu    the paper preset's bf16 + remat step at the largest batch that fits, MFU, DDIM
         latency: the prepared one-shot run for a lent accelerator (issue 8).
  official  ours against the official PyTorch code (--src=DIR, the user's checkout) in one
         invocation, alternating fresh processes: paper_w16 step and DDIM call (issue 15).

Each suite lives in `experiments/benchmarks/<suite>.py` and exposes `main(argv)`.
"""
from __future__ import annotations

import importlib
import sys

SUITES = ("ops", "model", "train", "data", "step", "gpu", "official")


def main(argv: list[str] | None = None) -> int:
  argv = list(sys.argv[1:] if argv is None else argv)
  if not argv or argv[0] not in SUITES:
    print(f"usage: python -m experiments.benchmark {{{'|'.join(SUITES)}}} [flags]; got {argv[:1]}",
          file=sys.stderr)
    return 2
  module = importlib.import_module(f"experiments.benchmarks.{argv[0]}")
  return int(module.main(argv[1:]) or 0)


if __name__ == "__main__":
  sys.exit(main())
