"""Denoiser benchmark: parameters, forward FLOPs, forward / forward+backward time and memory.

  python -m experiments.benchmark model --scale=tiny|small|paper|paper_w16 [--batch=N]
      [--dtype=float32|bfloat16] [--remat] [--attention=auto|xla|cudnn|chunked]
      [--representation=heatmap|regression] [--repeats=N] [--compare] [--time | --no-time]
      [--compile]

Reports
  * parameters, counted on `jax.eval_shape` (nothing allocated);
  * forward and forward+backward FLOPs from XLA's cost analysis of the lowered program, and
    the ratio to an analytic count of the convolutions / dense layers / attention matmuls
    (the reference measured in the same run);
  * (unless skipped) wall time per call (median of --repeats after one warm-up) of the jitted
    forward and of a jitted value_and_grad of an x0 loss, with XLA's memory analysis of each
    compiled program (arguments + outputs + temporaries) and, on GPU, the allocator's peak;
  * with --compile and no timing, XLA's memory analysis of both programs, compiled, not run;
  * with --compare, the same timings for bfloat16, remat and chunked attention, as ratios to
    the baseline run in the same process.
By default time is measured except for paper-scale presets on CPU (eval_shape and FLOPs only).
"""
from __future__ import annotations

import statistics
import sys
import time

import jax
import jax.numpy as jnp

from uniinter_jax import models
from uniinter_jax.models import Denoiser, ModelConfig, analytic_forward_flops

from experiments import _cli

PAPER_SCALES = ("paper", "paper_w16")


# ---------------------------------------------------------------------------- programs
def _forward(cfg):
  def f(variables, x_t, t, uiv, text):
    return Denoiser(cfg).apply(variables, x_t, t, uiv, text, train=False)
  return jax.jit(f)


def _train_step(cfg):
  """value_and_grad of mean((x0_hat - x_t)^2): a stand-in loss with the full backward pass."""
  def loss(variables, x_t, t, uiv, text):
    out = Denoiser(cfg).apply(variables, x_t, t, uiv, text, train=True)
    return jnp.mean(jnp.square(out - x_t))
  return jax.jit(jax.value_and_grad(loss))


def _flops(lowered) -> float:
  cost = lowered.cost_analysis()
  if isinstance(cost, (list, tuple)):
    cost = cost[0]
  return float(cost.get("flops", float("nan"))) if cost else float("nan")


def _abstract_args(cfg, batch):
  s = models.input_shapes(cfg, batch)
  return models.abstract_params(cfg), s["x_t"], s["t"], s["uiv"], s["text"]


def _concrete_args(cfg, batch, seed=0):
  key = jax.random.key(seed)
  k = jax.random.split(key, 4)
  s = models.input_shapes(cfg, batch)
  variables = models.init_params(cfg, k[0])
  x_t = jax.random.normal(k[1], s["x_t"].shape, jnp.float32)
  t = jnp.full(s["t"].shape, 500, jnp.int32)
  uiv = (jax.random.uniform(k[2], s["uiv"].shape) < 0.05).astype(jnp.float32)
  text = jax.random.normal(k[3], s["text"].shape, jnp.float32)
  return variables, x_t, t, uiv, text


def _memory_bytes(compiled) -> float:
  m = compiled.memory_analysis()
  if m is None:
    return float("nan")
  return float(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
               - getattr(m, "alias_size_in_bytes", 0))


def _time(fn, args, repeats):
  jax.block_until_ready(fn(*args))  # warm-up (after compile)
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    times.append(time.perf_counter() - t0)
  return statistics.median(times)


def _gpu_peak():
  stats = jax.devices()[0].memory_stats() or {}
  return stats.get("peak_bytes_in_use")


def measure(cfg: ModelConfig, batch: int, repeats: int, do_time: bool, do_compile: bool = False) -> dict:
  """All figures for one config; times in seconds, memory in bytes, FLOPs per call.

  do_time: compile, run and time both programs. do_compile (without do_time): compile only and
  report XLA's memory analysis (nothing allocated)."""
  abstract = _abstract_args(cfg, batch)
  fwd, step = _forward(cfg), _train_step(cfg)
  t0 = time.perf_counter()
  fwd_lowered, step_lowered = fwd.lower(*abstract), step.lower(*abstract)
  r = {"params": models.count_params(abstract[0]), "fwd_flops": _flops(fwd_lowered),
       "step_flops": _flops(step_lowered), "analytic_fwd_flops": analytic_forward_flops(cfg, batch),
       "padded_fwd_flops": analytic_forward_flops(cfg, batch, count_padding=True),
       "lower_s": time.perf_counter() - t0}
  if not (do_time or do_compile):
    return r
  args = _concrete_args(cfg, batch) if do_time else None
  for name, lowered in (("fwd", fwd_lowered), ("step", step_lowered)):
    t0 = time.perf_counter()
    compiled = lowered.compile()
    r[f"{name}_compile_s"] = time.perf_counter() - t0
    r[f"{name}_mem"] = _memory_bytes(compiled)
    if do_time:
      r[f"{name}_s"] = _time(compiled, args, repeats)
  if do_time:
    r["gpu_peak"] = _gpu_peak()
  return r


# ---------------------------------------------------------------------------- reporting
def _fmt_bytes(n):
  if n is None or n != n:
    return "n/a"
  return f"{n / 2 ** 30:.3f} GiB" if n >= 2 ** 30 else f"{n / 2 ** 20:.1f} MiB"


def _print_report(label, cfg, batch, r):
  print(f"[{label}] batch={batch} dtype={cfg.dtype} remat={cfg.remat} attention={cfg.attention_impl} "
        f"representation={cfg.representation} device={jax.devices()[0].device_kind}")
  print(f"  parameters              {r['params']:,}")
  print(f"  forward FLOPs (XLA)     {r['fwd_flops'] / 1e9:,.2f} GFLOP"
        f"  ({r['fwd_flops'] / batch / 1e12:.4f} TFLOP per sample)")
  print(f"  forward FLOPs analytic  {r['analytic_fwd_flops'] / 1e9:,.2f} GFLOP"
        f"  (XLA / analytic = {r['fwd_flops'] / r['analytic_fwd_flops']:.4f}; in-volume conv taps)")
  print(f"  ... with padded taps    {r['padded_fwd_flops'] / 1e9:,.2f} GFLOP"
        f"  (what a dense conv kernel executes; XLA / padded = {r['fwd_flops'] / r['padded_fwd_flops']:.4f})")
  print(f"  fwd+bwd FLOPs (XLA)     {r['step_flops'] / 1e9:,.2f} GFLOP"
        f"  (fwd+bwd / fwd = {r['step_flops'] / r['fwd_flops']:.3f})")
  if "fwd_mem" in r and "fwd_s" not in r:
    print(f"  memory (XLA analysis)   forward {_fmt_bytes(r['fwd_mem'])}, fwd+bwd {_fmt_bytes(r['step_mem'])}"
          f" (compiled, not run; compile {r['fwd_compile_s']:.0f} s + {r['step_compile_s']:.0f} s)")
  elif "fwd_s" in r:
    print(f"  forward time            {r['fwd_s'] * 1e3:,.1f} ms  ({r['fwd_flops'] / r['fwd_s'] / 1e9:,.1f} GFLOP/s;"
          f" compile {r['fwd_compile_s']:.1f} s)")
    print(f"  fwd+bwd time            {r['step_s'] * 1e3:,.1f} ms  (fwd+bwd / fwd = {r['step_s'] / r['fwd_s']:.2f};"
          f" compile {r['step_compile_s']:.1f} s)")
    print(f"  memory (XLA analysis)   forward {_fmt_bytes(r['fwd_mem'])}, fwd+bwd {_fmt_bytes(r['step_mem'])}"
          " (arguments + outputs + temporaries)")
    if r.get("gpu_peak") is not None:
      print(f"  GPU allocator peak      {_fmt_bytes(r['gpu_peak'])}")
  if "fwd_s" not in r:
    print("  time                    skipped (paper scale on CPU: eval_shape and FLOPs only;"
          " --time forces, --compile adds XLA's memory analysis)")


def main(argv: list[str]) -> int:
  parser = _cli.ArgumentParser(prog="python -m experiments.benchmark model", description=__doc__.strip(),
         epilog="Examples:\n  python -m experiments.benchmark model --scale=tiny\n  python -m experiments.benchmark model --scale=paper --compile --no-time\n  python -m experiments.benchmark model --scale=small --compare --batch=2\n")
  parser.add_argument("--scale", required=True, choices=models.preset_names())
  parser.add_argument("--batch", type=_cli.positive_int, default=2)
  parser.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
  parser.add_argument("--remat", action="store_true")
  parser.add_argument("--attention", default="auto", choices=("auto", "xla", "cudnn", "chunked"))
  parser.add_argument("--chunk", type=int, default=1024, help="query block for --attention=chunked")
  parser.add_argument("--representation", default="heatmap", choices=("heatmap", "regression"))
  parser.add_argument("--repeats", type=_cli.positive_int, default=3)
  parser.add_argument("--compare", action="store_true",
                      help="also time bfloat16, remat and chunked attention against this baseline")
  parser.add_argument("--compile", dest="do_compile", action="store_true",
                      help="without timing: compile (no run) and report XLA's memory analysis")
  timing = parser.add_mutually_exclusive_group()
  timing.add_argument("--time", dest="do_time", action="store_true", default=None)
  timing.add_argument("--no-time", dest="do_time", action="store_false")
  args = parser.parse_args(argv)
  if args.batch < 1 or args.repeats < 1:
    print(f"--batch and --repeats must be >= 1, got {args.batch}, {args.repeats}", file=sys.stderr)
    return 2

  on_cpu = jax.devices()[0].platform == "cpu"
  do_time = args.do_time if args.do_time is not None else not (on_cpu and args.scale in PAPER_SCALES)
  cfg = models.get_preset(args.scale, dtype=args.dtype, remat=args.remat,
                          attention_impl=args.attention, attention_chunk_size=args.chunk,
                          representation=args.representation)
  print(f"model benchmark: scale={args.scale} jax={jax.__version__} backend={jax.default_backend()}")
  base = measure(cfg, args.batch, args.repeats, do_time, args.do_compile)
  _print_report("baseline", cfg, args.batch, base)
  if args.compare:
    if not do_time:
      print("--compare needs timing; skipped")
      return 0
    variants = {"bfloat16": cfg.replace(dtype="bfloat16"), "remat": cfg.replace(remat=True),
                "chunked attention": cfg.replace(attention_impl="chunked")}
    print("variants (ratio to the baseline above, same process):")
    for label, vcfg in variants.items():
      if vcfg == cfg:
        continue
      r = measure(vcfg, args.batch, args.repeats, True)
      print(f"  {label:18s} fwd {r['fwd_s'] * 1e3:8.1f} ms (x{r['fwd_s'] / base['fwd_s']:.2f})"
            f"  fwd+bwd {r['step_s'] * 1e3:8.1f} ms (x{r['step_s'] / base['step_s']:.2f})"
            f"  fwd+bwd memory {_fmt_bytes(r['step_mem'])} (x{r['step_mem'] / base['step_mem']:.2f})")
  return 0


if __name__ == "__main__":
  sys.exit(main(sys.argv[1:]))
