"""Data-pipeline throughput next to training speed: `python -m experiments.benchmark data`.

Measures, for the `unified:<scale>` config on the synthetic benchmark, the
host pipeline's samples/s (generation + preparation + collation + text
features, through the real `Loader`) with 0 and `--workers` threads, after
one warm batch, and next to it the same scale's training samples/s (the
`train` suite's worker, data excluded). The pipeline is not the bottleneck
when its samples/s exceed the trainer's.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from experiments import _cli
from experiments.benchmarks import _measure


def _loader_rate(scale: str, workers: int, batches: int) -> dict:
  from experiments.configs import base
  from uniinter_jax.run import data as data_lib
  config = base.get_config("unified", scale)
  config.data.num_workers = workers
  b = int(config.train.batch_size)
  loader, _ = data_lib.make_loader(config, batch_size=b)
  next(loader)  # warm: first generation of the samples it touches
  t0 = time.perf_counter()
  for _ in range(batches):
    next(loader)
  dt = time.perf_counter() - t0
  loader.close()
  return {"samples_per_s": b * batches / dt, "batch": b}


def main(argv: list[str]) -> int:
  p = _cli.ArgumentParser(prog="python -m experiments.benchmark data", description=__doc__.strip(),
    epilog="Examples:\n  python -m experiments.benchmark data --scales=tiny --workers=2\n  python -m experiments.benchmark data --scales=tiny,small --batches=40\n")
  p.add_argument("--scales", default="tiny", type=_cli.scale_list)
  p.add_argument("--workers", type=int, default=2)
  p.add_argument("--batches", type=_cli.positive_int, default=20)
  p.add_argument("--train-steps", type=int, default=3)
  p.add_argument("--worker", nargs=2, metavar=("SCALE", "WORKERS"), help=argparse.SUPPRESS)
  a = p.parse_args(argv)
  if a.worker:
    print(json.dumps(_loader_rate(a.worker[0], int(a.worker[1]), a.batches)))
    return 0
  print("| scale | batch | pipeline samples/s (0 threads) | pipeline samples/s "
        f"({a.workers} threads) | training samples/s | pipeline / training |")
  print("|---|---|---|---|---|---|")
  for scale in a.scales.split(","):
    r0 = _measure.run_worker("experiments.benchmarks.data", ["--worker", scale, "0", "--batches", str(a.batches)])
    rw = _measure.run_worker("experiments.benchmarks.data",
                             ["--worker", scale, str(a.workers), "--batches", str(a.batches)])
    tr = _measure.run_worker("experiments.benchmarks.train", ["--worker", scale, "--steps", str(a.train_steps)])
    print(f"| {scale} | {r0['batch']} | {r0['samples_per_s']:.1f} | {rw['samples_per_s']:.1f} | "
          f"{tr['samples_per_s']:.2f} | {r0['samples_per_s'] / tr['samples_per_s']:.0f}x |", flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main(sys.argv[1:]))
