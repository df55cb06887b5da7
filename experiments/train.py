"""Train Uni-Inter: `python -m experiments.train --config=experiments/configs/unified.py:tiny --workdir=runs/tiny`.

Overrides: `--config.train.num_steps=200 --config.data.root=/data --config.seed=1`.
Multi-host: every process runs the same command with --coordinator, --num_processes and
--process_id (or $JAX_COORDINATOR_ADDRESS, $JAX_NUM_PROCESSES, $JAX_PROCESS_ID).
Re-running the same command resumes from the latest checkpoint in --workdir.
"""
from __future__ import annotations

from absl import app, flags
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file("config", "experiments/configs/unified.py",
                                          "training config file, with a scale suffix: file.py:tiny|small|paper")
_WORKDIR = flags.DEFINE_string("workdir", None, "directory for checkpoints, logs and the config", required=True)
_COORD = flags.DEFINE_string("coordinator", None, "jax.distributed coordinator host:port (multi-process)")
_NPROC = flags.DEFINE_integer("num_processes", None, "number of processes (multi-process)")
_PID = flags.DEFINE_integer("process_id", None, "this process's id (multi-process)")
_QUIET = flags.DEFINE_bool("quiet", False, "no progress line")


def main(argv):
  del argv
  from absl import logging
  logging.set_verbosity(logging.WARNING)
  from uniinter_jax.train import loop, sharding
  sharding.maybe_initialize_distributed(_COORD.value, _NPROC.value, _PID.value)
  out = loop.train(_CONFIG.value, _WORKDIR.value, verbose=not _QUIET.value)
  m = out["metrics"]
  if m:
    import jax
    if jax.process_index() == 0:
      print(f"done: step {out['step']} loss {m['loss']:.4f} ({m.get('steps_per_s', 0):.2f} steps/s)", flush=True)


if __name__ == "__main__":
  app.run(main)
