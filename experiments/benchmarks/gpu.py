"""The paper preset's training step and DDIM latency on an accelerator (the GPU goals).

  python -m experiments.benchmark gpu [--scale=paper] [--steps=5] [--ddim-steps=100]
      [--attention=chunked] [--chunk=2048] [--max-batch=64] [--peak-tflops=T] [--out=DIR]

One prepared run for a lent device (e.g. `run` with `--out=$OUT`): every case runs in a fresh
worker process, so an out-of-memory failure cannot poison the next one.
  1. Batch search: the training step (bf16 compute, remat, the fused loss, XLA / cuDNN convs,
     chunked attention) is compiled at batch 1; XLA's memory analysis of that program and the
     device's memory limit give the largest power-of-two batch predicted to fit (at most
     --max-batch); that batch is compiled and run, halving it until a step runs.
  2. At that batch: min / median step time over --steps steps after the first, samples/s,
     the allocator's peak, and model FLOPs utilisation: 3 x the analytic forward FLOPs
     (`uniinter_jax.models.analytic_forward_flops`; forward + backward, remat's
     recomputation not counted) per step over the card's dense bf16 peak (looked up from the
     device kind, or --peak-tflops).
  3. DDIM: one sample, --ddim-steps denoiser calls jitted as one scan, timed on the first call
     after compilation.
Writes gpu_benchmark.json and gpu_benchmark.md under --out (default: runs/benchmarks) and
prints the markdown. On a CPU it runs too (the test does, at scale tiny), without MFU unless
--peak-tflops is given and without a device memory limit (--max-batch bounds the search).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

from experiments import _cli
from experiments.benchmarks import _measure

MODULE = "experiments.benchmarks.gpu"
# Dense bf16 peak, TFLOP/s, by a substring of `device_kind` (first match wins).
BF16_PEAK_TFLOPS = (("H100 PCIe", 756.0), ("H100", 989.4), ("H200", 989.4), ("GH200", 989.4),
                    ("A100", 312.0), ("L40S", 362.0), ("L4", 121.0))


def peak_tflops(device_kind: str) -> float | None:
  """The card's dense bf16 peak in TFLOP/s, or None for an unknown kind."""
  for name, tflops in BF16_PEAK_TFLOPS:
    if name.lower() in device_kind.lower():
      return tflops
  return None


def build(scale: str, batch: int, attention: str, chunk: int):
  """(setup, config, implementation): the unified config at `scale` (`programs.build`) with
  bf16 + remat, the given attention and the fused loss."""
  from experiments.benchmarks import programs
  return programs.build(scale, batch, loss_fused=True, dtype="bfloat16", remat=True,
                        attention_impl=attention, attention_chunk_size=chunk)


def _device_info() -> dict:
  import jax
  d = jax.devices()[0]
  stats = d.memory_stats() or {}
  return {"platform": d.platform, "device_kind": d.device_kind, "bytes_limit": stats.get("bytes_limit")}


def step_worker(scale: str, batch: int, steps: int, attention: str, chunk: int, compile_only: bool) -> dict:
  import jax
  from experiments.benchmarks import programs
  from uniinter_jax.models import analytic_forward_flops
  setup, config, impl = build(scale, batch, attention, chunk)
  out = {"case": "step", "batch": batch, **_device_info(),
         "model_flops": 3.0 * analytic_forward_flops(setup.model, batch)}
  state, b, compiled, out["compile_s"] = programs.step_program(setup, config, impl, batch)
  mem = compiled.memory_analysis()
  out["xla_bytes"] = int(mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
                         - mem.alias_size_in_bytes)
  out["xla_temp_bytes"] = int(mem.temp_size_in_bytes)
  if compile_only:
    return out
  holder = {"state": state}

  def run():
    holder["state"], metrics = compiled(holder["state"], b)
    holder["metrics"] = jax.block_until_ready(metrics)

  out["first_s"] = _measure.timings(run, 1)["min_s"]
  out.update(_measure.timings(run, steps))
  out["loss"] = float(holder["metrics"]["loss"])
  out["finite"] = bool(holder["metrics"]["finite"] > 0)
  stats = jax.devices()[0].memory_stats() or {}
  out["device_peak_bytes"] = stats.get("peak_bytes_in_use")
  return out


def ddim_worker(scale: str, ddim_steps: int, attention: str, chunk: int) -> dict:
  from experiments.benchmarks.programs import ddim_program
  setup, _, _ = build(scale, 1, attention, chunk)
  compile_s, run = ddim_program(setup, ddim_steps)
  total = _measure.timings(run, 1)["min_s"]
  return {"case": "ddim", "ddim_steps": ddim_steps, "compile_s": compile_s, "sample_s": total,
          "per_call_s": total / ddim_steps, **_device_info()}


def search_batch(one: dict, max_batch: int) -> int:
  """The largest power of two <= max_batch whose predicted memory fits the device limit, given
  the batch-1 program's XLA memory (arguments count once, temporaries scale with the batch)."""
  limit = one.get("bytes_limit")
  if not limit:
    return max_batch
  fixed = max(one["xla_bytes"] - one["xla_temp_bytes"], 0)
  per_sample = max(one["xla_temp_bytes"], 1)
  fit = max(1, int((0.9 * limit - fixed) // per_sample))
  return min(max_batch, 2 ** int(math.log2(fit)))


def markdown(results: dict) -> str:
  s, d = results.get("step"), results.get("ddim")
  dev = (s or d or {}).get("device_kind", "?")
  lines = [f"GPU benchmark ({results['scale']} preset, bf16 compute + remat, fused loss, "
           f"attention {results['attention']} / {results['chunk']}), device: {dev}", ""]
  if s:
    lines += ["| batch | compile | step min / median | samples/s | model TFLOP/step | MFU (bf16 peak) | device peak memory |",
              "|---|---|---|---|---|---|---|"]
    mfu = f"{100 * s['mfu']:.1f} % of {s['peak_tflops']:.0f} TFLOP/s" if s.get("mfu") is not None else "- (unknown peak)"
    peak = _measure.fmt_bytes(s["device_peak_bytes"]) if s.get("device_peak_bytes") else "-"
    lines.append(f"| {s['batch']} | {s['compile_s']:.1f} s | {s['min_s']:.3f} / {s['median_s']:.3f} s | "
                 f"{s['samples_per_s']:.2f} | {s['model_flops'] / 1e12:.2f} | {mfu} | {peak} |")
  for b, why in results.get("failed", []):
    lines.append(f"\nbatch {b} did not run: {why}")
  if results.get("ddim_failed"):
    lines.append(f"\nDDIM did not run: {results['ddim_failed']}")
  if d:
    lines.append(f"\nDDIM, one sample, {d['ddim_steps']} steps: {d['sample_s']:.2f} s per sample "
                 f"({d['per_call_s'] * 1e3:.1f} ms per denoiser call; compile {d['compile_s']:.1f} s)")
  return "\n".join(lines)


def main(argv=None) -> int:
  p = _cli.ArgumentParser(prog="python -m experiments.benchmark gpu", description=__doc__.strip(),
    epilog="Examples:\n  python -m experiments.benchmark gpu\n  python -m experiments.benchmark gpu --scale=tiny --steps=2 --ddim-steps=5   # a CPU smoke test\n  python -m experiments.benchmark gpu --max-batch=32 --attention=cudnn\n")
  p.add_argument("--scale", default="paper", choices=("paper", "paper_w16", "small", "tiny"),
                 help="model scale: paper (default), paper_w16, small, tiny (the test)")
  p.add_argument("--steps", type=_cli.positive_int, default=5)
  p.add_argument("--ddim-steps", type=int, default=100)
  p.add_argument("--no-ddim", action="store_true")
  p.add_argument("--attention", default="chunked", help="auto, xla, cudnn or chunked")
  p.add_argument("--chunk", type=int, default=2048, help="query block of the chunked attention")
  p.add_argument("--max-batch", type=_cli.positive_int, default=64)
  p.add_argument("--peak-tflops", type=float, default=0.0, help="dense bf16 peak; 0: from the device kind")
  p.add_argument("--out", default="runs/benchmarks")
  p.add_argument("--worker", choices=("step", "ddim"), help=argparse.SUPPRESS)
  p.add_argument("--batch", type=int, default=1, help=argparse.SUPPRESS)
  p.add_argument("--compile-only", action="store_true", help=argparse.SUPPRESS)
  a = p.parse_args(argv)
  if a.max_batch < 1 or a.steps < 1 or a.ddim_steps < 1:
    p.error(f"--max-batch, --steps and --ddim-steps must be >= 1, got {a.max_batch}, {a.steps}, {a.ddim_steps}")
  if a.worker == "step":
    print(json.dumps(step_worker(a.scale, a.batch, a.steps, a.attention, a.chunk, a.compile_only)))
    return 0
  if a.worker == "ddim":
    print(json.dumps(ddim_worker(a.scale, a.ddim_steps, a.attention, a.chunk)))
    return 0

  common = ["--scale", a.scale, "--attention", a.attention, "--chunk", str(a.chunk)]

  def worker(*args):
    r = _measure.run_worker(MODULE, [*common, *args])
    print("#", json.dumps(r), flush=True)
    return r

  results = {"scale": a.scale, "attention": a.attention, "chunk": a.chunk, "failed": []}
  try:
    one = worker("--worker", "step", "--batch", "1", "--compile-only")
    batch = search_batch(one, a.max_batch)
  except RuntimeError as e:  # e.g. the batch-1 program does not compile: still try to run batch 1
    results["failed"].append((1, "compile-only: " + str(e).strip().splitlines()[-1][:300]))
    batch = 1
  while batch >= 1 and "step" not in results:
    try:
      s = worker("--worker", "step", "--batch", str(batch), "--steps", str(a.steps))
    except RuntimeError as e:  # out of memory, typically
      results["failed"].append((batch, str(e).strip().splitlines()[-1][:300]))
      batch //= 2
      continue
    s["samples_per_s"] = batch / s["median_s"]
    peak = a.peak_tflops or peak_tflops(s["device_kind"])
    s["peak_tflops"] = peak
    s["mfu"] = s["model_flops"] / s["median_s"] / (peak * 1e12) if peak else None
    results["step"] = s
  if not a.no_ddim:
    try:
      results["ddim"] = worker("--worker", "ddim", "--ddim-steps", str(a.ddim_steps))
    except RuntimeError as e:  # keep the step's results
      results["ddim_failed"] = str(e).strip().splitlines()[-1][:300]
  text = markdown(results)
  print("\n" + text)
  os.makedirs(a.out, exist_ok=True)
  with open(os.path.join(a.out, "gpu_benchmark.json"), "w") as f:
    json.dump(results, f, indent=2)
  with open(os.path.join(a.out, "gpu_benchmark.md"), "w") as f:
    f.write(text + "\n")
  return 0 if "step" in results else 1



if __name__ == "__main__":
  sys.exit(main())
