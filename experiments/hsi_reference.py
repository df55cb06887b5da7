"""What a perfect generator would score on HSI: `python -m experiments.hsi_reference --workdir=RUN`.

On the synthetic benchmark, the data's own conditional distribution can be sampled: for each
of evaluate's HSI test windows (the run's data, the same sequences and sliding windows), the
windows of a pool of `--num_walks` fresh walks of the HSI generator whose conditions lie within
`--radius` metres of the test window's (ABC rejection), each moved into its frame
(`uniinter_jax.eval.reference`). Scored with evaluate's TRUMANS protocol, next to the ground
truth and the mean motion (the run's train windows, as evaluate):

  data's sampler          `--draws` of the matches per window, each draw one repetition (as
                          evaluate's samples): what a generator of the data's own
                          distribution scores with one sample;
  data's conditional mean the mean of every match: the best single guess for each window.

The draws are the data's conditional distribution given a condition within the radius; a
smaller radius is closer to the condition itself and needs a larger pool (the table gives the
matches per window). The pool is drawn apart from every split, so the rows use no test motion
but to frame it. The run's checkpoint is loaded for its windows only; nothing is sampled from
the model. Writes `<out>/hsi_reference.md` and
`hsi_reference.json`.

Examples:
  python -m experiments.hsi_reference --workdir=runs/unified_tiny
  python -m experiments.hsi_reference --workdir=runs/unified_tiny --num_walks=40000 --radius=0.02
"""
from __future__ import annotations

import os
import sys
import time

from absl import flags

from experiments import _cli

# A private FlagValues, as in evaluate: tests call `main` directly.
FLAGS = flags.FlagValues()

_WORKDIR = flags.DEFINE_string("workdir", None, "the training run whose HSI test windows to use (required)",
                               flag_values=FLAGS)
_WALKS = flags.DEFINE_integer("num_walks", 10000, "walks of the HSI generator in the pool", flag_values=FLAGS)
_RADIUS = flags.DEFINE_float("radius", 0.03, "ABC radius: the largest distance in condition (metres) of a "
                             "matching pool window", flag_values=FLAGS)
_K = flags.DEFINE_integer("draws", 20, "matches drawn per test window (the sampler's repetitions)",
                          flag_values=FLAGS)
_SEQS = flags.DEFINE_integer("num_sequences", 2, "HSI test sequences (the first ones, as evaluate's "
                             "--num_sequences)", flag_values=FLAGS)
_SEED = flags.DEFINE_integer("seed", 0, "the seed of the pool and of the draws", flag_values=FLAGS)
_OUT = flags.DEFINE_string("out", None, "output directory (default <workdir>/eval)", flag_values=FLAGS)

SAMPLER, COND_MEAN = "data's sampler", "data's conditional mean"
COLUMNS = (("mpjpe_cm", "MPJPE (cm)", 2), ("troot_cm", "T-root (cm)", 2), ("goal_dist_cm", "Goal Dist (cm)", 1),
           ("foot_sliding", "foot sliding", 1))


def reference(workdir: str, num_walks: int, radius: float, k: int, num_sequences: int, seed: int = 0) -> dict:
  """The table's rows (TRUMANS figures) and the matches per window; see the module doc."""
  import numpy as np

  from uniinter_jax.data import synthetic
  from uniinter_jax.eval import protocols as P
  from uniinter_jax.eval import reference as R
  from uniinter_jax.eval import report
  from uniinter_jax.generate import Generator
  from uniinter_jax.run import data as data_lib

  if int(num_sequences) < 1:
    raise ValueError(f"num_sequences: expected >= 1, got {num_sequences}")
  gen = Generator.from_workdir(workdir)
  config = gen.config
  source, root = data_lib.resolve_source(config)
  if source != "synthetic" or "hsi" not in list(config.data.tasks):
    raise ValueError(f"workdir: expected a run trained on the synthetic benchmark's hsi task, got data "
                     f"{source!r} with tasks {list(config.data.tasks)}")
  ds = [d for d in data_lib.datasets(config, source, root, "test") if d.task == "hsi"][0]
  n = min(int(num_sequences), len(ds))
  probes = [i for i in range(n) if ds.probe_mode(i) is not None]
  if probes:
    raise ValueError(f"num_sequences: test sequences {probes} are probe conditions, whose distribution is their "
                     f"two modes, not the generator's walks; use num_sequences <= {probes[0]}")
  samples = [ds[i] for i in range(n)]  # task_samples's first n: evaluate's sequences
  episodes = [ds.hsi_episode(i) for i in range(n)]
  batch = report.windows(gen, samples, "sliding")
  T = gen.num_frames
  world = lambda x: Generator.to_world(np.asarray(x), batch)  # noqa: E731
  gts = world(batch["joints"])
  t0 = time.perf_counter()
  pool = R.hsi_pool(ds.config, num_walks, T, seed=seed)
  pool_s = time.perf_counter() - t0
  rng = np.random.default_rng(int(seed))
  draws, means, matches, walks = [], [], [], []
  for w, (i, a) in enumerate(zip(batch["sequence"].tolist(), batch["start"].tolist())):
    frames = episodes[i].joints[a:a + T]
    if np.abs(frames - gts[w]).max() > 1e-3:
      raise ValueError(f"workdir: the run's window {w} (sequence {i}, frame {a}) is not the generator's frames "
                       f"{a}..{a + T - 1}; the reference needs the synthetic data unresampled")
    post = pool.posterior(episodes[i], a, radius, k, rng)
    draws.append(post["draws"])
    means.append(post["mean"])
    matches.append(post["matches"])
    walks.append(post["walks"])
  draws = np.stack(draws)
  train = report.windows(gen, report.task_samples(config, "hsi", "train", 0), "sliding")
  mean = np.asarray(train["joints"]).mean(axis=0)
  mean_world = world(np.broadcast_to(mean, (len(gts),) + mean.shape))
  goals = world(np.asarray(batch["goal"])[:, None])[:, 0]
  rows = {report.GT: gts[:, None], report.MEAN: mean_world[:, None], SAMPLER: draws,
          COND_MEAN: np.stack(means)[:, None]}
  figures = {label: P.trumans(p, gts, goals, batch["is_last"]) for label, p in rows.items()}
  return {"workdir": os.path.abspath(workdir), "sequences": n, "windows": len(gts), "num_walks": int(num_walks),
          "pool_windows": int(len(pool.refs)), "radius_m": float(radius), "draws": int(k), "seed": int(seed),
          "rows": figures, "matches": matches, "matched_walks": walks, "pool_s": pool_s}


def markdown(result: dict) -> str:
  lines = [f"# HSI: the data's own conditional distribution ({result['workdir']})", "",
           f"{result['sequences']} test sequences, {result['windows']} windows; a pool of {result['num_walks']} walks "
           f"({result['pool_windows']} windows), radius {100 * result['radius_m']:g} cm: "
           f"{min(result['matches'])}-{max(result['matches'])} matching windows per test window, from "
           f"{min(result['matched_walks'])}-{max(result['matched_walks'])} walks; {result['draws']} drawn per "
           f"window.", "",
           "| row | " + " | ".join(c[1] for c in COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
  for label, fig in result["rows"].items():
    cells = []
    for key, _, digits in COLUMNS:
      s = f"{fig[key]:.{digits}f}"
      if fig.get(f"{key}_ci", 0) > 0:
        s += f" +- {fig[f'{key}_ci']:.{digits}f}"
      cells.append(s)
    lines.append(f"| {label} | " + " | ".join(cells) + " |")
  return "\n".join(lines) + "\n"


def main(argv=None) -> int:
  argv = list(sys.argv if argv is None else argv)
  status = _cli.help_or_parse(__doc__, FLAGS, argv)
  if status is not None:
    return status
  if not _WORKDIR.value:
    return _cli.fail("--workdir: required: the training run whose HSI windows to use, e.g. --workdir=runs/unified_tiny")
  if not os.path.isdir(_WORKDIR.value):
    return _cli.fail(f"--workdir: expected a training run directory, got {_WORKDIR.value!r} (no such directory)")
  from absl import logging
  logging.set_verbosity(logging.WARNING)
  try:
    result = reference(_WORKDIR.value, _WALKS.value, _RADIUS.value, _K.value, _SEQS.value, _SEED.value)
  except (ValueError, FileNotFoundError) as e:
    msg = _cli.flag_error(e, list(FLAGS) + ["k"])
    if msg is None:
      raise
    return _cli.fail(msg.replace("--k:", "--draws:"))
  out = _OUT.value or os.path.join(_WORKDIR.value, "eval")
  _cli.write_report(os.path.join(out, "hsi_reference.md"), os.path.join(out, "hsi_reference.json"),
                    markdown(result), result)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
