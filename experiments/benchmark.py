"""Benchmarks: `python -m experiments.benchmark <suite> [flags]`.

Suites (each prints ratios against a reference measured in the same run):
  ops    UIV construction, Gaussian heatmap targets and decoding.
  model  denoiser parameters, FLOPs, forward / forward+backward time and memory.
  train  training samples/s and peak memory for tiny and small.
  data   the host pipeline's samples/s next to training samples/s.
  step   paper_w16 full training step, faithful vs optimised, and DDIM.
  gpu    the paper preset's bf16 + remat step at the largest batch that fits, MFU, DDIM
         latency: the prepared one-shot run for a lent accelerator.
  floor  the training step (or, --case=ddim, a DDIM sample) against its matrix-product floor:
         every product of the compiled program (loop trip counts included) timed alone on
         this machine, program / floor.
  sampler  the sampler's denoiser output (the voxel distributions) against its reference (the
         logits, then their softmax), alternating in one process.
  official  ours against the official PyTorch code (--src=DIR, the user's checkout) in one
         invocation, alternating fresh processes: paper_w16 step and DDIM call.

Each suite lives in `experiments/benchmarks/<suite>.py` and exposes `main(argv)`;
`python -m experiments.benchmark <suite> --help` lists its flags.

Examples:
  python -m experiments.benchmark ops
  python -m experiments.benchmark model --scale=tiny
  python -m experiments.benchmark train --scales=tiny --steps=3
  python -m experiments.benchmark step --compile-only
  python -m experiments.benchmark gpu --scale=tiny --steps=2 --ddim-steps=5
  python -m experiments.benchmark floor --scale=paper_w16 --batch=2
  python -m experiments.benchmark floor --case=ddim --ddim-steps=5
  python -m experiments.benchmark sampler --scale=tiny --batch=32
"""
from __future__ import annotations

import importlib
import sys

SUITES = ("ops", "model", "train", "data", "step", "gpu", "floor", "sampler", "official")


def main(argv: list[str] | None = None) -> int:
  argv = list(sys.argv[1:] if argv is None else argv)
  if argv[:1] in (["-h"], ["--help"]):
    print(__doc__.strip())
    return 0
  if not argv or argv[0] not in SUITES:
    got = repr(argv[0]) if argv else "nothing"
    print(f"suite: expected one of {'|'.join(SUITES)} (python -m experiments.benchmark <suite> [flags]; "
          f"--help lists them), got {got}", file=sys.stderr)
    return 2
  module = importlib.import_module(f"experiments.benchmarks.{argv[0]}")
  return int(module.main(argv[1:]) or 0)


if __name__ == "__main__":
  sys.exit(main())
