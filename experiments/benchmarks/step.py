"""Full training step at `paper_w16`: `python -m experiments.benchmark step [flags]`.

  python -m experiments.benchmark step [--variants=faithful,optimised] [--batch=2] [--steps=3]
      [--breakdown] [--ddim-steps=3] [--no-ddim] [--compile-only]

Each (variant, phase) runs in a fresh worker process: it builds the `unified:paper` training
config with the model replaced by the `paper_w16` preset (48^3, T = 40, K = 22, 14,113,392
parameters), one synthetic batch from the real loader, the real `train_step`
(uniinter_jax/train/step.py: UIV, targets, noising, forward, losses, backward, Adam, EMA),
jits it with the state donated, and reports
  * compile time, XLA's cost analysis (FLOPs) and memory analysis of the compiled program;
  * peak memory: growth of the resident set during the first call after compilation
    (`_measure.peak_growth_bytes`, peak reset first) and the worker's whole-process peak;
  * time per step: min / median of --steps further calls (--faithful-steps for faithful).
Variants:
  faithful   float32, attention_impl='xla' (full N x N), conv_impl='xla', dense targets and
             softmax volumes in the loss (loss.fused=False), no remat.
  optimised  conv_impl='matmul', attention_impl='chunked' (128-query blocks),
             LossConfig(fused=True), and the
             gradient taken one sample at a time (`train_step(..., num_microbatches=batch)`;
             --microbatches to change; + --opt-remat for remat, off by default), run with
             XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false (--no-xla-flags).
Phases (--breakdown, optimised only): 'forward' (loss_fn value: UIV, targets, noising,
forward, losses), 'grad' (its value_and_grad), 'step' (the full train_step).
DDIM: `diffusion.ddim_sample` with the optimised model, one sample, --ddim-steps denoiser
calls (jitted as one scan, timed after compilation: --ddim-repeats runs after the first, or
the first alone with 0); seconds per call x 100 gives the 100-step figure (scaled, not run
in full, unless --ddim-steps=100). `--variants=` runs the DDIM case alone.
Ratios against the official code come only from `python -m experiments.benchmark official`,
which runs both sides in the same invocation; this suite compares our two paths.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

from experiments import _cli
from experiments.benchmarks import _measure

MODULE = "experiments.benchmarks.step"
# XLA's memory-minimising scheduler instead of the concurrency-optimised one (~6 % less
# temporary memory for the optimised step, same speed within noise on 2 cores).
OPTIMISED_XLA_FLAGS = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
# Query block of the chunked attention: a [128, 13,824] f32 score block (7 MB) stays in this
# CPU's 32 MB L3; 1024 (28 MB blocks) made one 24^3 attention's forward + backward 2.4x slower.
OPTIMISED_CHUNK = 128


def build(variant: str, batch: int, remat: bool = False):
  """(setup, config) of `variant` at paper_w16 (see the module docstring)."""
  from experiments.configs import base
  from uniinter_jax.models import get_preset
  from uniinter_jax.train import Setup
  config = base.get_config("unified", "paper")
  overrides = dict(conv_impl="xla", attention_impl="xla")  # the faithful reference path
  if variant == "optimised":
    overrides = dict(conv_impl="matmul", attention_impl="chunked", attention_chunk_size=OPTIMISED_CHUNK,
                     remat=remat)
  elif variant != "faithful":
    raise ValueError(f"variant: expected 'faithful' or 'optimised', got {variant!r}")
  model = get_preset("paper_w16", **overrides)
  config.model = dataclasses.asdict(model)
  config.train.batch_size = batch
  config.data.text_encoder = "hash"
  setup = Setup.from_config(config)
  setup = dataclasses.replace(setup, loss=dataclasses.replace(setup.loss, fused=variant == "optimised"))
  return setup, config


def _batch(config, batch: int):
  from uniinter_jax.train import data as data_lib
  from uniinter_jax.train.step import DEVICE_KEYS
  loader, _ = data_lib.make_loader(config, batch_size=batch)
  host = next(loader)
  return {k: host[k] for k in DEVICE_KEYS if k in host}


def ddim_program(setup, ddim_steps: int, return_compiled: bool = False):
  """(compile seconds, run): one DDIM sample of `ddim_steps` denoiser calls with `setup`'s model
  (initial parameters, empty conditions), decoded to joints, jitted as one scan: the sampler's
  own path (`generate.sample_joints`, what `Generator.sample` runs per pair); run() samples and
  blocks. return_compiled: also the compiled program, (compile seconds, run, compiled)."""
  import jax
  import jax.numpy as jnp
  from uniinter_jax.generate import sample_joints
  from uniinter_jax.models import Denoiser, init_params
  cfg = setup.model
  variables = init_params(cfg, jax.random.key(0))
  g = tuple(cfg.grid_shape)
  uiv = jnp.zeros((1, cfg.num_frames) + g + (3,), jnp.float32)
  text = jnp.zeros((1, cfg.text_dim), jnp.float32)

  def sample(variables, uiv, text, key):
    return sample_joints(setup, Denoiser(cfg), variables, uiv, text, key, num_steps=ddim_steps)

  t0 = time.perf_counter()
  compiled = jax.jit(sample).lower(variables, uiv, text, jax.random.key(1)).compile()
  compile_s = time.perf_counter() - t0
  run = lambda: jax.block_until_ready(compiled(variables, uiv, text, jax.random.key(1)))  # noqa: E731
  return (compile_s, run, compiled) if return_compiled else (compile_s, run)


def worker(variant: str, phase: str, batch: int, steps: int, remat: bool, compile_only: bool,
           ddim_steps: int, microbatches: int = 1, faithful_steps: int = 1, ddim_repeats: int = 2) -> dict:
  _measure.reset_peak()
  rss0 = _measure._status_kib("VmRSS")
  import jax
  import jax.numpy as jnp
  from uniinter_jax.train import create_state, make_train_step
  from uniinter_jax.train import step as step_lib
  setup, config = build(variant, batch, remat)
  micro = microbatches if variant == "optimised" else 1
  out = {"variant": variant, "phase": phase, "batch": batch, "device": jax.devices()[0].platform,
         "num_microbatches": micro,
         "model": {k: getattr(setup.model, k) for k in ("dtype", "remat", "attention_impl", "conv_impl")},
         "fused_loss": setup.loss.fused}
  if phase == "ddim":
    out["compile_s"], run = ddim_program(setup, ddim_steps)
    out["first_s"], out["peak_bytes"] = _measure.peak_growth_bytes(run)
    if ddim_repeats > 0:
      res = _measure.timings(run, ddim_repeats)
    else:  # the first call after compilation is the measurement
      res = {"min_s": out["first_s"], "median_s": out["first_s"], "repeats": 1}
    out.update(res, ddim_steps=ddim_steps, per_call_s=res["median_s"] / ddim_steps,
               per_sample_100_s=100 * res["median_s"] / ddim_steps)
    return out

  state = jax.jit(lambda: create_state(setup, 0))()
  b = _batch(config, batch)
  key = jax.random.key(3)
  ids = jnp.arange(batch, dtype=jnp.int32)
  if phase == "step":
    fn = jax.jit(make_train_step(setup, num_microbatches=micro), donate_argnums=0)
    args = (state, b)
  elif phase == "forward":
    fn = jax.jit(lambda p, bb: step_lib.loss_fn(p, setup, bb, key, ids)[0])
    args = (state.params, b)
  elif phase == "grad":
    fn = jax.jit(lambda p, bb: step_lib._grads(p, setup, bb, key, ids, micro))
    args = (state.params, b)
  else:
    raise ValueError(f"phase: expected step, forward, grad or ddim, got {phase!r}")
  t0 = time.perf_counter()
  compiled = fn.lower(*args).compile()
  out["compile_s"] = time.perf_counter() - t0
  cost = compiled.cost_analysis()
  cost = cost[0] if isinstance(cost, (list, tuple)) else cost
  out["xla_flops"] = float(cost.get("flops", 0.0)) if cost else 0.0
  mem = compiled.memory_analysis()
  out["xla_memory"] = {k: int(getattr(mem, k + "_in_bytes")) for k in
                       ("argument_size", "output_size", "temp_size", "alias_size", "generated_code_size")}
  if compile_only:
    return out
  holder = {"state": state}

  def run():
    if phase == "step":
      holder["state"], holder["metrics"] = compiled(holder["state"], b)
      return jax.block_until_ready(holder["metrics"])
    return jax.block_until_ready(compiled(*args))

  out["first_s"], out["peak_bytes"] = _measure.peak_growth_bytes(run)
  out.update(_measure.timings(run, steps if variant == "optimised" else faithful_steps))
  if phase == "step":
    out["loss"] = float(holder["metrics"]["loss"])
    out["finite"] = float(holder["metrics"]["finite"])
  out["process_peak_bytes"] = (_measure._status_kib("VmHWM") - rss0) * 1024
  return out


def main(argv=None) -> int:
  p = _cli.ArgumentParser(prog="python -m experiments.benchmark step", description=__doc__.strip(),
    epilog="Examples:\n  python -m experiments.benchmark step --compile-only\n  python -m experiments.benchmark step --faithful-steps 1 --breakdown --ddim-steps 10\n  python -m experiments.benchmark step --variants=optimised --microbatches=2\n")
  p.add_argument("--variants", default="faithful,optimised")
  p.add_argument("--batch", type=_cli.positive_int, default=2)
  p.add_argument("--steps", type=_cli.positive_int, default=3)
  p.add_argument("--breakdown", action="store_true", help="also forward / forward+backward of the optimised step")
  p.add_argument("--opt-remat", action="store_true", help="optimised variant with remat=True")
  p.add_argument("--microbatches", type=int, default=0,
                 help="optimised variant's num_microbatches (0: the batch size, i.e. one sample at a time)")
  p.add_argument("--compile-only", action="store_true", help="memory / cost analysis only, nothing run")
  p.add_argument("--faithful-steps", type=int, default=1,
                 help="timed steps of the faithful variant (each takes minutes on 2 cores)")
  p.add_argument("--ddim-steps", type=int, default=3)
  p.add_argument("--ddim-repeats", type=int, default=2,
                 help="timed DDIM runs after the first (0: time the first run after compilation only)")
  p.add_argument("--no-ddim", action="store_true")
  p.add_argument("--no-xla-flags", dest="xla_flags", action="store_false",
                 help=f"run the optimised variant without XLA_FLAGS={OPTIMISED_XLA_FLAGS}")
  p.add_argument("--worker", nargs=2, metavar=("VARIANT", "PHASE"), help=argparse.SUPPRESS)
  a = p.parse_args(argv)
  if a.worker:
    print(json.dumps(worker(a.worker[0], a.worker[1], a.batch, a.steps, a.opt_remat, a.compile_only,
                            a.ddim_steps, a.microbatches or a.batch, a.faithful_steps, a.ddim_repeats)))
    return 0

  def run(variant, phase):
    args = ["--worker", variant, phase, "--batch", str(a.batch), "--steps", str(a.steps),
            "--ddim-steps", str(a.ddim_steps), "--microbatches", str(a.microbatches),
            "--faithful-steps", str(a.faithful_steps), "--ddim-repeats", str(a.ddim_repeats)]
    args += ["--opt-remat"] * a.opt_remat + ["--compile-only"] * a.compile_only
    env = {"XLA_FLAGS": OPTIMISED_XLA_FLAGS} if variant == "optimised" and a.xla_flags else None
    r = _measure.run_worker(MODULE, args, env=env)
    print("#", json.dumps(r), flush=True)
    return r

  jobs = [(v, "step") for v in a.variants.split(",") if v]
  if a.breakdown:
    jobs += [("optimised", "forward"), ("optimised", "grad")]
  results = {}
  for v, ph in jobs:
    try:
      results[(v, ph)] = run(v, ph)
    except RuntimeError as e:  # e.g. out of memory
      print(f"# {v} {ph} failed: {str(e)[-400:]}", flush=True)
  print(f"\nstep benchmark: paper_w16, grid 48^3, T = 40, K = 22, batch {a.batch}; min / median of {a.steps} "
        f"(faithful: {a.faithful_steps}) steps after the first; peak = RSS growth during the first call after "
        f"compilation (fresh process); XLA GFLOP of a scanned (micro-batched) program count the body once")
  print("| variant | phase | compile | min / median | XLA GFLOP | GFLOP/s (median) | XLA memory (args + out + temp) "
        "| peak RSS growth | process peak | vs faithful time | vs faithful peak |")
  print("|---|---|---|---|---|---|---|---|---|---|---|")
  faithful = results.get(("faithful", "step"))
  for (v, ph), r in results.items():
    xm = r["xla_memory"]
    xla_bytes = xm["argument_size"] + xm["output_size"] + xm["temp_size"] - xm["alias_size"]
    if a.compile_only:
      print(f"| {v} | {ph} | {r['compile_s']:.1f} s | - | {r['xla_flops'] / 1e9:.1f} | - | "
            f"{_measure.fmt_bytes(xla_bytes)} | - | - | - | - |")
      continue
    med = r["median_s"]
    vs_f_t = vs_f_m = "-"
    if faithful and ph == "step" and "median_s" in faithful:
      vs_f_t = f"{faithful['median_s'] / med:.2f}x"
      vs_f_m = f"{faithful['peak_bytes'] / max(r['peak_bytes'], 1):.2f}x"
    print(f"| {v} | {ph} | {r['compile_s']:.1f} s | {r['min_s']:.2f} / {med:.2f} s | {r['xla_flops'] / 1e9:.1f} | "
          f"{r['xla_flops'] / med / 1e9:.1f} | {_measure.fmt_bytes(xla_bytes)} | {_measure.fmt_bytes(r['peak_bytes'])} | "
          f"{_measure.fmt_bytes(r['process_peak_bytes'])} | {vs_f_t} | {vs_f_m} |")
  if not a.no_ddim and not a.compile_only:
    d = run("optimised", "ddim")
    scaled = "measured in full" if a.ddim_steps == 100 else f"scaled from {a.ddim_steps} steps"
    print(f"\nDDIM, one sample, paper_w16 (optimised): {d['per_call_s']:.2f} s per denoiser call "
          f"(compile {d['compile_s']:.1f} s, {a.ddim_steps}-step scan min / median {d['min_s']:.2f} / "
          f"{d['median_s']:.2f} s over {d['repeats']} run(s)); 100 steps: {d['per_sample_100_s']:.1f} s per "
          f"sample ({scaled}); "
          f"peak {_measure.fmt_bytes(d['peak_bytes'])}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
