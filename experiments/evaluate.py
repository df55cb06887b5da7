"""Evaluate a trained run with the peers' protocols: `python -m experiments.evaluate --workdir=runs/tiny`.

For every task the run was trained on (config.data.tasks): HOI with OMOMO's best-of-S-by-MPJPE
and CHOIS's single-sample protocol, HHI with ReGenNet's FID / Diversity / MultiModality
(features from the motion evaluator, `uniinter_jax.eval.evaluator`, trained on the
synthetic train split on first use and cached), HSI with the TRUMANS metrics and Goal
Dist, and the synthetic benchmark's compound task (carry an object to a partner in a scene)
with the measures of its parts: MPJPE, T-root, foot sliding, contact with the object, Partner
Dist and scene penetration. Compound is scored by default when the run trained on it
(data.include_compound); `--tasks=...,compound` scores it zero-shot on a run that did not,
on the same synthetic test split. Rows: the ground truth, the mean-motion predictor (the
train split's mean window), the run itself and any `--baseline_workdir` (e.g. the
`regression` run trained with the same budget: the paper's "w/o space dist" ablation).
Writes `<out>/<name>.md` and `<out>/<name>.json` (checkpoint, protocol, split, seeds,
counts, every figure) and prints the tables.

The defaults are sized to print the table on a 2-core CPU in minutes after the README's
tiny training: all the windows of 2 test sequences per task, and of 16 for HHI, whose FID
needs about as many windows as the evaluator has features (`report.DEFAULT_SEQUENCES`).
The sampler is the run's config.sampling unless --num_steps / --eta say otherwise: the tiny
recipe's 5 DDIM steps at eta 1, the official and paper configs' 100 at eta 0. The paper's
settings are `--num_steps=100 --eta=0 --num_samples=20` over the whole split
(`--num_sequences=0`).

Examples:
  python -m experiments.evaluate --workdir=runs/hoi_tiny
  python -m experiments.evaluate --workdir=runs/unified_tiny --tasks=hoi,hsi --num_sequences=4
  python -m experiments.evaluate --workdir=runs/unified_tiny --tasks=hoi,hhi,hsi,compound
  python -m experiments.evaluate --workdir=runs/hoi_small --baseline_workdir=runs/hoi_small_regression
  python -m experiments.evaluate --workdir=runs/unified_tiny --num_steps=100 --eta=0 --num_samples=20 --num_sequences=0
"""
from __future__ import annotations

import os
import sys
import time

from absl import flags

from experiments import _cli

# A private FlagValues: tests call `main` directly, beside other entry points' flags.
FLAGS = flags.FlagValues()

_WORKDIR = flags.DEFINE_string("workdir", None, "the training run to evaluate (required)", flag_values=FLAGS)
_BASELINES = flags.DEFINE_list("baseline_workdir", [], "further runs evaluated identically (e.g. the regression "
                               "ablation), comma-separated", flag_values=FLAGS)
_STEP = flags.DEFINE_integer("step", None, "checkpoint step (default: the latest)", flag_values=FLAGS)
_NO_EMA = flags.DEFINE_bool("no_ema", False, "use the raw parameters instead of the EMA", flag_values=FLAGS)
_TASKS = flags.DEFINE_list("tasks", [], "tasks to evaluate, comma-separated from hoi, hhi, hsi, compound "
                           "(default: the run's config.data.tasks, plus compound when it trained with "
                           "data.include_compound); compound on a run that did not train on it is scored "
                           "zero-shot on the synthetic test split", flag_values=FLAGS)
_SPLIT = flags.DEFINE_string("split", "test", "dataset split", flag_values=FLAGS)
_SEQS = flags.DEFINE_integer("num_sequences", None, "test sequences of every task (0: the whole split; default: "
                             "2 per task, 16 for HHI)", flag_values=FLAGS)
_WINDOWS = flags.DEFINE_enum("windows", "sliding", ["sliding", "official"],
                             "evaluation windows: every T-frame window tiling a sequence, or the official start only", flag_values=FLAGS)
_SAMPLES = flags.DEFINE_integer("num_samples", 20, "HOI: samples per window (OMOMO best-of; CHOIS repeats)", flag_values=FLAGS)
_REPS = flags.DEFINE_integer("repetitions", 3, "HHI / HSI: samples per window, i.e. seeds of the protocol", flag_values=FLAGS)
_DDIM, _ETA = _cli.define_sampler_flags(FLAGS)
_SPACING = _cli.define_spacing_flag(FLAGS)
_GUIDANCE = flags.DEFINE_float("guidance", None, "classifier-free guidance weight (default none)", flag_values=FLAGS)
_SEED = flags.DEFINE_integer("seed", 0, "sampling seed", flag_values=FLAGS)
_CHUNK = _cli.define_chunk_flag(FLAGS)
_OUT = flags.DEFINE_string("out", None, "output directory (default <workdir>/eval)", flag_values=FLAGS)
_NAME = flags.DEFINE_string("name", None, "output file stem (default eval_step<step>)", flag_values=FLAGS)
_EVALUATOR_DIR = flags.DEFINE_string("evaluator_dir", None, "motion-evaluator cache (default: "
                                     "<parent of workdir>/evaluators)", flag_values=FLAGS)


def main(argv=None) -> int:
  argv = list(sys.argv if argv is None else argv)
  status = _cli.help_or_parse(__doc__, FLAGS, argv)
  if status is not None:
    return status
  if not _WORKDIR.value:
    return _cli.fail("--workdir: required: the training run to evaluate, e.g. --workdir=runs/hoi_tiny")
  for d in [_WORKDIR.value] + list(_BASELINES.value):
    if not os.path.isdir(d):
      flag = "--workdir" if d == _WORKDIR.value else "--baseline_workdir"
      return _cli.fail(f"{flag}: expected a training run directory, got {d!r} (no such directory)")
  from absl import logging
  logging.set_verbosity(logging.WARNING)
  try:
    return _evaluate()
  except (ValueError, FileNotFoundError) as e:
    msg = _cli.flag_error(e, list(FLAGS))
    if msg is None:
      raise
    return _cli.fail(msg)


def _evaluate() -> int:
  from uniinter_jax.eval import report
  t0 = time.perf_counter()
  workdir = os.path.abspath(_WORKDIR.value)
  num_steps, eta = _cli.sampler_settings(workdir, _DDIM.value, _ETA.value)  # default: the run's config.sampling
  settings = report.Settings(split=_SPLIT.value, num_sequences=_SEQS.value, windows=_WINDOWS.value, num_samples=_SAMPLES.value,
                             repetitions=_REPS.value, num_steps=num_steps, eta=eta,
                             spacing=_SPACING.value, guidance=_GUIDANCE.value, seed=_SEED.value, chunk=_CHUNK.value)
  evaluator_dir = _EVALUATOR_DIR.value or os.path.join(os.path.dirname(workdir), "evaluators")
  result = report.evaluate_runs(workdir, list(_BASELINES.value), settings, tasks=list(_TASKS.value) or None,
                                step=_STEP.value, ema=not _NO_EMA.value, evaluator_dir=evaluator_dir,
                                progress=print)
  out = _OUT.value or os.path.join(workdir, "eval")
  name = _NAME.value or f"eval_step{result['runs'][0]['step']}"
  result["wall_s"] = time.perf_counter() - t0
  _cli.write_report(os.path.join(out, f"{name}.md"), os.path.join(out, f"{name}.json"), report.markdown(result),
                    result)
  print(f"wrote {os.path.join(out, name)}.md and .json ({result['wall_s']:.0f} s)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
