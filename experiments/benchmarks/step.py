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
  optimised  the trainer's path: every 'auto' switch as `run.setup.implementation` resolves it
             for this backend (conv, attention, fused loss, noise, micro-batches;
             --microbatches to change them; + --opt-remat for remat, off by default).
Phases (--breakdown, optimised only): 'forward' (loss_fn value: UIV, targets, noising,
forward, losses), 'grad' (its value_and_grad), 'step' (the full train_step).
DDIM: `diffusion.ddim_sample` with the optimised model, one sample, --ddim-steps denoiser
calls (jitted as one scan, timed after compilation: --ddim-repeats runs after the first, or
the first alone with 0); seconds per call x 100 gives the 100-step figure (scaled, not run
in full, unless --ddim-steps=100). `--variants=` runs the DDIM case alone.
Ratios against the official code come only from `python -m experiments.benchmark official`,
which runs both sides in the same invocation; this suite compares the faithful and the
default paths of this implementation.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from experiments import _cli
from experiments.benchmarks import _measure

MODULE = "experiments.benchmarks.step"
VARIANTS = ("faithful", "optimised")


def build(variant: str, batch: int, remat: bool = False):
  """(setup, config, implementation) of `variant` at paper_w16 (`programs.build`): 'faithful'
  is the reference path, 'optimised' the config's 'auto' switches as the trainer resolves them."""
  from experiments.benchmarks import programs
  if variant == "faithful":
    return programs.build("paper_w16", batch, loss_fused=False, conv_impl="xla", attention_impl="xla")
  if variant == "optimised":
    return programs.build("paper_w16", batch, remat=remat)
  raise ValueError(f"variant: expected one of {VARIANTS}, got {variant!r}")


def worker(variant: str, phase: str, batch: int, steps: int, remat: bool, compile_only: bool,
           ddim_steps: int, microbatches: int = 1, faithful_steps: int = 1, ddim_repeats: int = 2) -> dict:
  _measure.reset_peak()
  rss0 = _measure.status_kib("VmRSS")
  import jax
  import jax.numpy as jnp
  from uniinter_jax.run import create_state
  from uniinter_jax.train import step as step_lib
  from experiments.benchmarks import programs
  setup, config, impl = build(variant, batch, remat)
  micro = (microbatches or impl["num_microbatches"]) if variant == "optimised" else 1
  out = {"variant": variant, "phase": phase, "batch": batch, "device": jax.devices()[0].platform,
         "num_microbatches": micro,
         "model": {k: getattr(setup.model, k) for k in ("dtype", "remat", "attention_impl", "conv_impl")},
         "fused_loss": setup.loss.fused}
  if phase == "ddim":
    out["compile_s"], run = programs.ddim_program(setup, ddim_steps)
    out["first_s"], out["peak_bytes"] = _measure.peak_growth_bytes(run)
    if ddim_repeats > 0:
      res = _measure.timings(run, ddim_repeats)
    else:  # the first call after compilation is the measurement
      res = {"min_s": out["first_s"], "median_s": out["first_s"], "repeats": 1}
    out.update(res, ddim_steps=ddim_steps, per_call_s=res["median_s"] / ddim_steps,
               per_sample_100_s=100 * res["median_s"] / ddim_steps)
    return out

  key = jax.random.key(3)
  ids = jnp.arange(batch, dtype=jnp.int32)
  if phase == "step":
    state, b, compiled, out["compile_s"] = programs.step_program(setup, config, {**impl, "num_microbatches": micro},
                                                                 batch)
    args = (state, b)
  elif phase in ("forward", "grad"):
    state = jax.jit(lambda: create_state(setup, 0))()
    b = programs.one_batch(config, batch)
    args = (state.params, b)
  else:
    raise ValueError(f"phase: expected step, forward, grad or ddim, got {phase!r}")
  if phase == "forward":
    fn = jax.jit(lambda p, bb: step_lib.loss_fn(p, setup, bb, key, ids)[0])
  elif phase == "grad":
    fn = jax.jit(lambda p, bb: step_lib.loss_and_grads(p, setup, bb, key, ids, micro))
  if phase != "step":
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
  out["process_peak_bytes"] = (_measure.status_kib("VmHWM") - rss0) * 1024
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
                 help="optimised variant's num_microbatches (0: what the trainer's 'auto' picks)")
  p.add_argument("--compile-only", action="store_true", help="memory / cost analysis only, nothing run")
  p.add_argument("--faithful-steps", type=int, default=1,
                 help="timed steps of the faithful variant (each takes minutes on 2 cores)")
  p.add_argument("--ddim-steps", type=int, default=3)
  p.add_argument("--ddim-repeats", type=int, default=2,
                 help="timed DDIM runs after the first (0: time the first run after compilation only)")
  p.add_argument("--no-ddim", action="store_true")
  p.add_argument("--worker", nargs=2, metavar=("VARIANT", "PHASE"), help=argparse.SUPPRESS)
  a = p.parse_args(argv)
  if a.worker:
    print(json.dumps(worker(a.worker[0], a.worker[1], a.batch, a.steps, a.opt_remat, a.compile_only,
                            a.ddim_steps, a.microbatches, a.faithful_steps, a.ddim_repeats)))
    return 0

  def run(variant, phase):
    args = ["--worker", variant, phase, "--batch", str(a.batch), "--steps", str(a.steps),
            "--ddim-steps", str(a.ddim_steps), "--microbatches", str(a.microbatches),
            "--faithful-steps", str(a.faithful_steps), "--ddim-repeats", str(a.ddim_repeats)]
    args += ["--opt-remat"] * a.opt_remat + ["--compile-only"] * a.compile_only
    r = _measure.run_worker(MODULE, args)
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
