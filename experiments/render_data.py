"""Renders synthetic samples (one per task) to a PNG: `python -m experiments.render_data --out F.png`.

Subject poses at 4 frames coloured from dark (start) to yellow (end); the
partner in blue, objects orange, scene grey, the HSI goal a red star.
"""
from __future__ import annotations

import argparse

from uniinter_jax.data.synthetic import SyntheticConfig, make_datasets
from uniinter_jax.viz.plots import render_samples


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--out", default="docs/images/synthetic_examples.png")
  p.add_argument("--split", default="train")
  p.add_argument("--index", type=int, default=0)
  p.add_argument("--seed", type=int, default=0)
  a = p.parse_args(argv)
  datasets = make_datasets(SyntheticConfig(seed=a.seed), a.split)
  samples = [ds[a.index] for ds in datasets.values()]
  fig = render_samples(samples, [f"{s.task}: {s.text}" for s in samples])
  fig.savefig(a.out, dpi=90)
  print(f"wrote {a.out} ({', '.join(s.task for s in samples)})")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
