"""Train Uni-Inter: `python -m experiments.train --config=hoi:tiny`.

--config takes a name, hoi | hhi | hsi | unified (1:1:1 by task), with an optional scale
:tiny, :small or :paper (the default: the paper's hyper-parameters), or a config file
(experiments/configs/hoi.py:tiny, or your own). --workdir defaults to runs/<task>_<scale>;
running the same command again resumes from its latest checkpoint.

Before the first step the compiled step is checked against the memory there is (XLA's memory
analysis against the device's memory, or the host's on CPU): when it does not fit, the step
runs in micro-batches (one line says how many), or training stops with a one-line error that
says what fits. --memory_limit=12GB sets the budget instead; --memory_limit=off skips the check.

Examples:
  python -m experiments.train --config=hoi:tiny
  python -m experiments.train --config=unified:small --workdir=runs/unified_small
  python -m experiments.train --config=hoi --config.train.batch_size=8 --config.train.num_microbatches=4
  python -m experiments.train --config=experiments/configs/hhi.py:tiny --config.train.num_steps=200 \\
      --config.data.root=/data/uniinter --config.seed=1
Multi-host: every process runs the same command with --coordinator, --num_processes and
--process_id (or $JAX_COORDINATOR_ADDRESS, $JAX_NUM_PROCESSES, $JAX_PROCESS_ID).
"""
from __future__ import annotations

import os
import sys

from absl import flags
from ml_collections import config_flags

from experiments import _cli

# A private FlagValues: tests call `main` directly, beside other entry points' flags.
FLAGS = flags.FlagValues()
_CONFIG = config_flags.DEFINE_config_file(
    "config", os.path.join(_cli.CONFIG_DIR, "unified.py") + ":paper",
    "hoi|hhi|hsi|unified[:tiny|small|paper] or a config file (file.py:scale); override fields with "
    "--config.train.num_steps=200", flag_values=FLAGS)
flags.DEFINE_string("workdir", None, "checkpoints, logs and the config (default runs/<task>_<scale>)",
                    flag_values=FLAGS)
flags.DEFINE_string("memory_limit", "auto", "bytes the step may use: auto (the device's or host's available "
                    "memory), a size such as 12GB, or off (no check)", flag_values=FLAGS)
flags.DEFINE_string("coordinator", None, "jax.distributed coordinator host:port (multi-process)", flag_values=FLAGS)
flags.DEFINE_integer("num_processes", None, "number of processes (multi-process)", flag_values=FLAGS)
flags.DEFINE_integer("process_id", None, "this process's id (multi-process)", flag_values=FLAGS)
flags.DEFINE_bool("quiet", False, "no progress line", flag_values=FLAGS)

SMALLER = {"official": ("small", "tiny"), "paper": ("small", "tiny"), "small": ("tiny",), "tiny": ()}


def default_workdir(config) -> str:
  """runs/<task>_<scale> (runs/hoi_tiny for --config=hoi:tiny)."""
  return os.path.join("runs", f"{config.get('task', 'run')}_{config.get('scale', 'custom')}")


def _memory_limit(text: str) -> tuple[bool, int | None]:
  """--memory_limit -> (check, limit bytes or None for the available memory)."""
  t = str(text).strip().lower()
  if t in ("auto", ""):
    return True, None
  if t in ("off", "none", "0"):
    return False, None
  from uniinter_jax.train import memory
  return True, memory.parse_bytes(text)


def what_fits(config, limit_bytes: int | None) -> str:
  """'; fits: --config=hoi:small (batch 8, ...)' for the smaller scales of the config's task
  (each compiled and checked like the run itself), or what is left to try."""
  from experiments.configs import base
  from uniinter_jax.run import data as data_lib
  from uniinter_jax.train import loop, memory, sharding
  from uniinter_jax.run.setup import Setup
  task, scale = config.get("task"), config.get("scale")
  if task not in base.TASK_MIX or scale not in SMALLER:
    return "; try a smaller model or batch"
  if not SMALLER[scale]:
    return f"; {task}:tiny is the smallest config"
  found = []
  for smaller in SMALLER[scale]:
    c = base.get_config(task, smaller)
    c.data = config.data  # the same data (its point counts set the batch's shapes)
    setup = Setup.from_config(c)
    mesh = sharding.make_mesh()
    loader, _ = data_lib.make_loader(c, batch_size=sharding.check_batch_size(int(c.train.batch_size), mesh))
    try:
      p = loop.memory_plan(c, setup, mesh, loader, limit_bytes=limit_bytes)
    except memory.MemoryPlanError:
      continue
    finally:
      loader.close()
    found.append(f"--config={task}:{smaller} (batch {c.train.batch_size}, {p.num_microbatches} micro-batch(es), "
                 f"{memory.fmt_bytes(p.need_bytes)})")
  if not found:
    return f"; neither {' nor '.join(f'{task}:{s}' for s in SMALLER[scale])} fits either"
  return "; fits: " + " or ".join(found)


def main(argv=None) -> int:
  argv = list(sys.argv if argv is None else argv)
  if _cli.wants_help(argv):
    return _cli.print_help(__doc__, FLAGS)
  try:
    argv, _ = _cli.expand_config_flag(argv)
  except ValueError as e:
    return _cli.fail(e)
  saved, sys.argv = sys.argv, argv  # ml_collections reads the --config.* overrides from sys.argv
  try:
    err = _cli.parse_flags(FLAGS, argv)
  finally:
    sys.argv = saved
  if err:
    return _cli.fail(err)
  try:
    check, limit = _memory_limit(FLAGS.memory_limit)
  except ValueError as e:
    return _cli.fail(e)
  config = _CONFIG.value
  workdir = FLAGS.workdir or default_workdir(config)
  from absl import logging
  logging.set_verbosity(logging.WARNING)
  flags.FLAGS.mark_as_parsed()  # absl logging reads the global flags
  from uniinter_jax.train import loop, memory, sharding
  sharding.maybe_initialize_distributed(FLAGS.coordinator, FLAGS.num_processes, FLAGS.process_id)
  try:
    out = loop.train(config, workdir, verbose=not FLAGS.quiet, memory_check=check, memory_limit_bytes=limit)
  except memory.MemoryPlanError as e:
    return _cli.fail(f"--config={config.get('name', '?')}: {e}{what_fits(config, limit)}")
  except FileNotFoundError as e:  # a data file of the layout the root matched (the message names it)
    return _cli.fail(e)
  except ValueError as e:
    # Config values the library refuses ("train.batch_size = 3 must be ..."): name the override flag.
    msg = _cli.flag_error(e, list(config.keys()), prefix="--config.")
    if msg is None:
      raise
    return _cli.fail(msg)
  m = out["metrics"]
  if m:
    import jax
    if jax.process_index() == 0:
      print(f"done: step {out['step']} loss {m['loss']:.4f} ({m.get('steps_per_s', 0):.2f} steps/s) in {workdir}",
            flush=True)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
