"""Orbax checkpoints in `<workdir>/checkpoints`: the TrainState, the data iterator's state,
the config (JSON) and a fingerprint of what the parameters mean (model config + grid).

Restore goes into an abstract target (`jax.eval_shape` of the state with the current
shardings), so a run saved on 2 devices resumes on 1. A checkpoint whose fingerprint differs
from the current config raises ValueError listing the differences.
"""
from __future__ import annotations

import json
import os

import jax
import orbax.checkpoint as ocp

from uniinter_jax.run import setup as setup_lib


def _config_json(config) -> dict:
  return json.loads(config.to_json_best_effort()) if hasattr(config, "to_json_best_effort") else dict(config)


class Checkpointer:
  """Wraps an orbax CheckpointManager with items state / loader / config / fingerprint."""

  def __init__(self, workdir: str, config, *, keep: int = 3, async_save: bool = False):
    self.directory = os.path.join(os.path.abspath(workdir), "checkpoints")
    self.config = config
    options = ocp.CheckpointManagerOptions(max_to_keep=int(keep), create=True,
                                           enable_async_checkpointing=bool(async_save))
    self.manager = ocp.CheckpointManager(self.directory, options=options,
                                         item_names=("state", "loader", "config", "fingerprint"))

  def latest_step(self) -> int | None:
    return self.manager.latest_step()

  def save(self, step: int, state, loader_state: dict, *, force: bool = True) -> bool:
    args = ocp.args.Composite(state=ocp.args.StandardSave(state),
                              loader=ocp.args.JsonSave(loader_state),
                              config=ocp.args.JsonSave(_config_json(self.config)),
                              fingerprint=ocp.args.JsonSave(setup_lib.fingerprint(self.config)))
    return self.manager.save(int(step), args=args, force=force)

  def check_fingerprint(self, step: int) -> None:
    """Raises ValueError when the checkpoint at `step` was made by a different model/grid."""
    saved = self.manager.restore(step, args=ocp.args.Composite(fingerprint=ocp.args.JsonRestore()))
    diffs = setup_lib.fingerprint_diff(dict(saved["fingerprint"]), setup_lib.fingerprint(self.config))
    if diffs:
      raise ValueError(f"checkpoint {self.directory} step {step} was written with a different config; "
                       f"refusing to restore (use a fresh --workdir or the original config). "
                       f"Differences: " + "; ".join(diffs[:12]) + (" ..." if len(diffs) > 12 else ""))

  def restore(self, step: int, abstract_state):
    """(state, loader_state) at `step`; abstract_state: ShapeDtypeStructs with shardings."""
    self.check_fingerprint(step)
    out = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract_state),
                                                             loader=ocp.args.JsonRestore()))
    return out["state"], dict(out["loader"])

  def wait(self) -> None:
    self.manager.wait_until_finished()

  def close(self) -> None:
    self.manager.wait_until_finished()
    self.manager.close()


def abstract_with_shardings(abstract_tree, sharding):
  """ShapeDtypeStructs carrying `sharding` (one sharding for every leaf)."""
  return jax.tree_util.tree_map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sharding),
                                abstract_tree)
