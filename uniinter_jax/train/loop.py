"""The training loop behind `python -m experiments.train`.

`train(config, workdir)` builds the data, the mesh and the state, resumes from the latest
checkpoint in `workdir` if there is one, runs `jax.jit(train_step)` (state replicated and
donated, batch sharded over ('data',)) and writes checkpoints, TensorBoard events,
metrics.jsonl and a progress line. SIGTERM / Ctrl-C save a checkpoint and stop cleanly. Each
resume appends one line to resumes.jsonl (`logging.RESUMES_FILE`): the step it resumed from,
when, and on how many processes and devices, so a results table can say which runs resumed.
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import time

import jax
import ml_collections
import numpy as np

from uniinter_jax.models import count_params
from uniinter_jax.run import checkpoint as ckpt_lib
from uniinter_jax.run import data as data_lib
from uniinter_jax.train import logging as log_lib
from uniinter_jax.train import memory as memory_lib
from uniinter_jax.run import setup as setup_lib
from uniinter_jax.train import sharding
from uniinter_jax.run.setup import Setup
from uniinter_jax.run.state import create_state
from uniinter_jax.train.step import make_train_step, term_gradient_norms

# Rough CPU cost of one paper-scale training sample (fwd + bwd ~ 3 x 4.6 TFLOP, ~100 GFLOP/s).
PAPER_CPU_SECONDS_PER_SAMPLE = 3 * 4611e9 / 100e9


class NonFiniteLossError(FloatingPointError):
  pass


class _Stop:
  """Turns SIGTERM / SIGINT into a flag the loop checks after each step."""

  def __init__(self):
    self.signal = None
    self._old = {}

  def __enter__(self):
    for s in (signal.SIGTERM, signal.SIGINT):
      try:
        self._old[s] = signal.signal(s, self._handle)
      except ValueError:  # not the main thread
        pass
    return self

  def _handle(self, signum, frame):
    if self.signal is not None:  # second signal: give up at once
      raise KeyboardInterrupt
    self.signal = signum

  def __exit__(self, *exc):
    for s, h in self._old.items():
      signal.signal(s, h)


def _say(msg: str) -> None:
  if jax.process_index() == 0:
    print(msg, flush=True)


def cpu_warning(config) -> str | None:
  """The expected cost of a paper-scale run on a CPU backend (None otherwise)."""
  if jax.default_backend() != "cpu" or config.scale != "paper":
    return None
  per_step = PAPER_CPU_SECONDS_PER_SAMPLE * int(config.train.batch_size)
  total = per_step * int(config.train.num_steps)
  return (f"warning: paper scale on a CPU backend: ~{per_step / 60:.0f} min per step of batch "
          f"{config.train.batch_size}, ~{total / 86400 / 365:.0f} years for {config.train.num_steps} steps; "
          f"use --config={config.task}:tiny for a CPU run")


def check_train_config(config) -> None:
  """ValueError naming the field for train.* values the loop cannot run with."""
  t = config.train
  for name in ("batch_size", "num_steps", "checkpoint_every", "log_every", "keep_checkpoints"):
    v = int(t[name])
    if v < 1:
      raise ValueError(f"train.{name}: expected >= 1, got {v}")
  m, b = int(t.get("num_microbatches", 1)), int(t.batch_size)
  if m < 1 or b % m:
    raise ValueError(f"train.num_microbatches: expected a divisor of train.batch_size = {b}, got {m}")
  if int(t.get("stop_at", 0)) < 0:
    raise ValueError(f"train.stop_at: expected >= 0 (0: no early stop), got {t.stop_at}")


def end_step(config) -> int:
  """The step a run stops at: train.num_steps, or train.stop_at when it is earlier (> 0)."""
  n = int(config.train.num_steps)
  return min(n, int(config.train.get("stop_at", 0)) or n)


def _abs_sum(tree) -> float:
  """sum |p| over a replicated tree (a cheap checksum that every process can compute)."""
  leaves = [np.abs(np.asarray(jax.device_get(x.addressable_data(0) if hasattr(x, "addressable_data") else x),
                              np.float64)).sum() for x in jax.tree_util.tree_leaves(tree)]
  return float(sum(leaves))


def _peek(loader) -> dict:
  """The loader's next batch, without moving it (for the step's shapes)."""
  position = loader.state()
  batch = next(loader)
  loader.restore(position)
  return batch


def memory_plan(config, setup: Setup, mesh, loader, *, limit_bytes: int | None = None) -> memory_lib.Plan:
  """Compiles the train step on abstract state (nothing allocated) and checks it against the
  memory there is (`memory.plan`): the configured `train.num_microbatches`, or the fewest
  micro-batches that fit (the plan's note says so), or `memory.MemoryPlanError`. The plan's
  compiled step is the one to train with."""
  rep, bsh = sharding.replicated(mesh), sharding.batch_sharding(mesh)
  seed = int(config.seed)
  abstract = ckpt_lib.abstract_with_shardings(jax.eval_shape(lambda: create_state(setup, seed)), rep)
  batch = sharding.host_batch_to_global(_peek(loader), mesh)

  def compile_step(m: int):
    fn = jax.jit(make_train_step(setup, num_microbatches=m), in_shardings=(rep, bsh), out_shardings=(rep, rep),
                 donate_argnums=0)
    return fn.lower(abstract, batch).compile()

  return memory_lib.plan(compile_step, batch=int(config.train.batch_size),
                         num_microbatches=setup_lib.num_microbatches(config),
                         state_bytes=memory_lib.tree_bytes(abstract),
                         grad_bytes=memory_lib.tree_bytes(abstract.params), limit_bytes=limit_bytes,
                         scale=str(config.get("name", "")))


@dataclasses.dataclass
class RunPlan:
  """What a run trains with, before any state exists: the config ('auto' micro-batches and
  the memory plan's choice resolved), its static Setup, the mesh, the loader, the compiled
  step (None: compiled at the first step) and the resolved implementation switches."""
  config: ml_collections.ConfigDict
  setup: Setup
  mesh: jax.sharding.Mesh
  loader: object
  compiled: object
  implementation: dict


def plan_run(config, workdir: str, *, memory_check: bool = True, memory_limit_bytes: int | None = None) -> RunPlan:
  """Resolves and checks the config, builds the data and, with `memory_check`, compiles the
  step against the memory there is (`memory_plan`); writes <workdir>/config.json and
  implementation.json. The caller closes `plan.loader`."""
  impl = setup_lib.implementation(config)  # the 'auto' switches, resolved for this backend
  if config.train.get("num_microbatches", 1) != impl["num_microbatches"]:  # 'auto' -> its int
    values = config.to_dict()
    values["train"]["num_microbatches"] = impl["num_microbatches"]
    config = ml_collections.ConfigDict(values)
  check_train_config(config)
  os.makedirs(workdir, exist_ok=True)
  setup = Setup.from_config(config)
  mesh = sharding.make_mesh()
  per_process = sharding.check_batch_size(int(config.train.batch_size), mesh)
  loader, desc = data_lib.make_loader(config, batch_size=per_process, process_index=jax.process_index(),
                                      process_count=jax.process_count())
  _say(desc)
  compiled = None
  if memory_check:
    try:
      plan = memory_plan(config, setup, mesh, loader, limit_bytes=memory_limit_bytes)
    except BaseException:
      loader.close()
      raise
    compiled = plan.compiled
    memory_lib.release_free_heap()  # the compiler's freed heap, before the step's buffers
    if plan.note:
      _say(plan.note)
      config = config.copy_and_resolve_references()
      config.train.num_microbatches = plan.num_microbatches
  warn = cpu_warning(config)
  if warn:
    _say(warn)
  impl["num_microbatches"] = int(config.train.num_microbatches)
  if jax.process_index() == 0:
    with open(os.path.join(workdir, "config.json"), "w") as f:
      f.write(config.to_json_best_effort(indent=2))
    with open(os.path.join(workdir, "implementation.json"), "w") as f:
      json.dump(impl, f, indent=2)
  return RunPlan(config, setup, mesh, loader, compiled, impl)


def restore_or_init(plan: RunPlan, workdir: str):
  """(state, checkpointer, latest saved step or None): the latest checkpoint of `workdir`
  (state and the loader's position, restored in place), else a fresh state from the seed."""
  config, setup = plan.config, plan.setup
  rep = sharding.replicated(plan.mesh)
  seed = int(config.seed)
  abstract = ckpt_lib.abstract_with_shardings(jax.eval_shape(lambda: create_state(setup, seed)), rep)
  ckpt = ckpt_lib.Checkpointer(workdir, config, keep=int(config.train.keep_checkpoints),
                               async_save=bool(config.train.async_checkpoints))
  latest = ckpt.latest_step()
  if latest is None:
    return jax.jit(lambda: create_state(setup, seed), out_shardings=rep)(), ckpt, None
  state, loader_state = ckpt.restore(latest, abstract)
  plan.loader.restore(loader_state)
  _say(f"resumed from {ckpt.directory} step {latest}")
  if jax.process_index() == 0:
    log_lib.append_resume(workdir, {"step": int(latest), "to_step": end_step(config),
                                    "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                                    "process_count": jax.process_count(), "device_count": jax.device_count()})
  return state, ckpt, latest


def run_steps(plan: RunPlan, state, ckpt, workdir: str, *, saved_at: int | None, verbose: bool = True):
  """Steps from `state` to train.num_steps (or train.stop_at): logs every train.log_every,
  checkpoints every train.checkpoint_every, at the end and on SIGTERM / Ctrl-C. Returns
  (state, step, last logged metrics). Closes the checkpointer, the logger and the loader."""
  config, setup, mesh, loader = plan.config, plan.setup, plan.mesh, plan.loader
  rep, bsh = sharding.replicated(mesh), sharding.batch_sharding(mesh)
  start = int(jax.device_get(state.step))
  num_steps = int(config.train.num_steps)
  end = end_step(config)
  compiled = plan.compiled  # the step the memory check compiled (same shardings, donation)
  p_step = compiled or jax.jit(make_train_step(setup, num_microbatches=int(config.train.num_microbatches)),
                               in_shardings=(rep, bsh), out_shardings=(rep, rep), donate_argnums=0)
  logger = log_lib.MetricsLogger(workdir, enabled=(jax.process_index() == 0))
  progress = log_lib.Progress(num_steps, start, enabled=verbose and jax.process_index() == 0)
  every_ckpt, every_log = int(config.train.checkpoint_every), int(config.train.log_every)
  last_metrics, t_log, n_log = {}, time.perf_counter(), 0
  step = start
  shares = None
  if bool(config.train.get("log_grad_shares", False)):
    shares = jax.jit(lambda st, b: term_gradient_norms(setup, st.params, b, jax.random.fold_in(st.rng, st.step)))
  try:
    with _Stop() as stop:
      while step < end:
        batch = sharding.host_batch_to_global(next(loader), mesh)
        if shares is not None and (step == 0 or step == end - 1):
          row = {"step": step, **{k: float(v) for k, v in jax.device_get(shares(state, batch)).items()}}
          if jax.process_index() == 0:
            with open(os.path.join(workdir, "grad_shares.jsonl"), "a") as f:
              f.write(json.dumps(row) + "\n")
        if compiled is None:  # compile now, then free the compiler's heap before the first run
          p_step = compiled = p_step.lower(state, batch).compile()
          memory_lib.release_free_heap()
        state, metrics = p_step(state, batch)
        step += 1
        n_log += 1
        m = jax.device_get(metrics)
        if not m["finite"] or not np.isfinite(m["loss"]):
          raise NonFiniteLossError(
              f"non-finite loss {float(m['loss'])} (grad norm {float(m['grad_norm'])}) at step {step}; stopping, "
              f"the last good checkpoint (step {saved_at}) in {ckpt.directory} is kept")
        if step % every_log == 0 or step == end:
          dt = time.perf_counter() - t_log
          sps = n_log / dt if dt > 0 else 0.0
          last_metrics = {k: float(v) for k, v in m.items()}
          last_metrics["steps_per_s"] = sps
          last_metrics["samples_per_s"] = sps * int(config.train.batch_size)
          logger.write(step, last_metrics)
          progress.update(step, last_metrics["loss"], sps)
          t_log, n_log = time.perf_counter(), 0
        if step % every_ckpt == 0 or step == end or stop.signal is not None:
          ckpt.save(step, state, loader.state())
          saved_at = step
        if stop.signal is not None:
          _say(f"\nsignal {stop.signal}: saved step {step} to {ckpt.directory}, stopping")
          break
  finally:
    progress.close()
    ckpt.close()
    logger.close()
    loader.close()
  return state, step, last_metrics


def train(config, workdir: str, *, verbose: bool = True, memory_check: bool = True,
          memory_limit_bytes: int | None = None) -> dict:
  """Runs (or resumes) training: `plan_run`, `restore_or_init`, `run_steps`. Returns {'step',
  'metrics' (last logged), 'state'}.

  memory_check: before the first step, compile the step and check it against the memory
    there is (`memory_plan`): micro-batches are chosen when that makes it fit (one line says
    so, and config.json records it), `memory.MemoryPlanError` when nothing does.
  memory_limit_bytes: the bytes the step may use (default: the device's or the host's
    available memory times `memory.HEADROOM`).
  """
  plan = plan_run(config, workdir, memory_check=memory_check, memory_limit_bytes=memory_limit_bytes)
  try:
    state, ckpt, latest = restore_or_init(plan, workdir)
  except BaseException:
    plan.loader.close()
    raise
  config = plan.config
  start = int(jax.device_get(state.step))
  end = end_step(config)
  _say(f"model {config.model.get('representation', 'heatmap')}: {count_params(state.params):,} parameters, "
       f"{plan.mesh.devices.size} device(s) x {jax.process_count()} process(es), global batch "
       f"{config.train.batch_size}, steps {start} -> {end}")
  _say("implementation (backend {backend}; 'auto' resolved): conv {conv_impl}, attention {attention_impl} "
       "(query blocks {attention_chunk_size}, key blocks {attention_key_chunk_size}), fused loss {loss_fused}, "
       "noise {noise_rng}, micro-batches {num_microbatches}".format(**plan.implementation))
  state, step, last_metrics = run_steps(plan, state, ckpt, workdir, saved_at=latest, verbose=verbose)
  final = {"step": step, **last_metrics, "param_abs_sum": _abs_sum(state.params)}
  with open(os.path.join(workdir, f"final_metrics.process{jax.process_index()}.json"), "w") as f:
    json.dump(final, f, indent=2)
  return {"step": step, "metrics": last_metrics, "state": state}
