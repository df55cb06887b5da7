"""Trains the motion evaluator (FID / Diversity / MultiModality features) and saves it.

  python -m experiments.train_evaluator --num_frames=16 --out=DIR

Saves into DIR/evaluator_T{T}_v{VERSION} (the path `get_or_train_evaluator(DIR, T)`
loads), prints the train / test accuracy, the wall time and where it saved.
See docs/metrics.md, "Motion evaluator".
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys

from uniinter_jax.eval import evaluator as E


def main(argv: list[str] | None = None) -> int:
  d = E.EvaluatorConfig()
  p = argparse.ArgumentParser(prog="python -m experiments.train_evaluator", description=__doc__.split("\n")[0])
  p.add_argument("--num_frames", type=int, default=d.num_frames, help="T (16 tiny model, 40 paper model)")
  p.add_argument("--out", default="evaluators", help="cache directory")
  p.add_argument("--steps", type=int, default=d.steps)
  p.add_argument("--seed", type=int, default=d.seed)
  p.add_argument("--batch_size", type=int, default=d.batch_size)
  p.add_argument("--train_sequences_per_task", type=int, default=d.train_sequences_per_task)
  p.add_argument("--overwrite", action="store_true", help="replace an existing evaluator at the target path")
  args = p.parse_args(argv)
  config = E.EvaluatorConfig(num_frames=args.num_frames, steps=args.steps, seed=args.seed,
                             batch_size=args.batch_size, train_sequences_per_task=args.train_sequences_per_task)
  path = E.evaluator_path(args.out, config.num_frames)
  if os.path.exists(path):
    if not args.overwrite:
      print(f"{path} exists; pass --overwrite to replace it", file=sys.stderr)
      return 1
  ev, report = E.train_evaluator(config, log=print)
  if os.path.exists(path):
    shutil.rmtree(path)
  saved = ev.save(path)
  print(json.dumps({k: v for k, v in report.items() if k != "train_class_counts"}, indent=2))
  print(f"train classes: {report['train_class_counts']}")
  print(f"train accuracy {report['train_accuracy']:.3f}, test accuracy {report['test_accuracy']:.3f} "
        f"(balanced {report['test_balanced_accuracy']:.3f}; majority {report['test_majority_accuracy']:.3f}, "
        f"chance {report['chance_accuracy']:.3f}), {report['wall_time_s']:.1f} s")
  print(f"saved to {saved}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
