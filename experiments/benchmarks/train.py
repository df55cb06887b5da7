"""Training throughput: `python -m experiments.benchmark train [--scales=tiny,small] [--steps=3]
[--reference=mixture-logits|filter-autodiff [--rounds=4]]`.

For each scale, a fresh worker process builds the `unified:<scale>` config on the synthetic
data, compiles the jitted train step (state donated, batch sharded over all devices) and
times `--steps` steps after one warm-up step. Prints samples/s (data loading included and
excluded) and the peak resident-memory growth of the worker.

`--reference=mixture-logits`: the worker compiles the step twice, ours and the step with the
jointwise skip's mixture scored through the blend's logits (`train.step.mixture_as_logits`, the
form before `losses.fused_mixture_terms`), and times `--rounds` rounds of `--steps` steps of each,
alternating, on one batch (a phase of the machine slows both alike). Prints both medians, the
ratio reference / ours and the two first steps' losses (the same to float rounding).
`--reference=filter-autodiff` likewise, against the step with the skip's separable filter
differentiated by autodiff (`models.skip.autodiff_filter`, the form before its Gram-form taps'
gradient).
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from experiments import _cli
from experiments.benchmarks import _measure


def _programs(scale: str):
  """(config, mesh, loader, new_state, new_step) of the `unified:<scale>` config: `new_state()`
  the initial state, replicated; `new_step()` the jitted train step, batch sharded, state donated."""
  import jax
  from experiments.configs import base
  from uniinter_jax.run import Setup, create_state
  from uniinter_jax.run import data as data_lib
  from uniinter_jax.train import make_train_step
  from uniinter_jax.train import sharding
  config = base.get_config("unified", scale)
  setup = Setup.from_config(config)
  mesh = sharding.make_mesh()
  rep, bsh = sharding.replicated(mesh), sharding.batch_sharding(mesh)
  loader, _ = data_lib.make_loader(config, batch_size=int(config.train.batch_size))
  new_state = lambda: jax.jit(lambda: create_state(setup, 0), out_shardings=rep)()  # noqa: E731
  new_step = lambda: jax.jit(make_train_step(setup), in_shardings=(rep, bsh), out_shardings=(rep, rep),  # noqa: E731
                             donate_argnums=0)
  return config, mesh, loader, new_state, new_step


def _worker(scale: str, steps: int) -> dict:
  import jax
  from uniinter_jax.train import sharding
  _measure.reset_peak()
  rss0 = _measure.status_kib("VmRSS")
  config, mesh, loader, new_state, new_step = _programs(scale)
  state, step = new_state(), new_step()
  t0 = time.perf_counter()
  state, m = step(state, sharding.host_batch_to_global(next(loader), mesh))
  jax.block_until_ready(m)
  compile_s = time.perf_counter() - t0
  batches = [sharding.host_batch_to_global(next(loader), mesh) for _ in range(steps)]
  t0 = time.perf_counter()
  for b in batches:
    state, m = step(state, b)
  jax.block_until_ready(m)
  dt = time.perf_counter() - t0
  t0 = time.perf_counter()
  for _ in range(steps):
    state, m = step(state, sharding.host_batch_to_global(next(loader), mesh))
  jax.block_until_ready(m)
  dt_data = time.perf_counter() - t0
  b = int(config.train.batch_size)
  return {"scale": scale, "batch": b, "steps": steps, "compile_and_first_step_s": compile_s,
          "step_s": dt / steps, "samples_per_s": b * steps / dt, "samples_per_s_with_data": b * steps / dt_data,
          "peak_rss_growth_bytes": (_measure.status_kib("VmHWM") - rss0) * 1024,
          "device": str(jax.devices()[0].platform), "num_devices": jax.device_count()}


REFERENCES = ("mixture-logits", "filter-autodiff")


def _reference_worker(scale: str, steps: int, rounds: int, reference: str) -> dict:
  import contextlib

  import jax
  import numpy as np
  from uniinter_jax.models import skip
  from uniinter_jax.train import sharding
  from uniinter_jax.train import step as step_lib
  contexts = {"mixture-logits": step_lib.mixture_as_logits, "filter-autodiff": skip.autodiff_filter}
  config, mesh, loader, new_state, new_step = _programs(scale)
  batch = sharding.host_batch_to_global(next(loader), mesh)
  progs = {}
  for name, ctx in (("ours", contextlib.nullcontext), ("reference", contexts[reference])):
    state, fn = new_state(), new_step()
    t0 = time.perf_counter()
    with ctx():
      compiled = fn.lower(state, batch).compile()
    compile_s = time.perf_counter() - t0
    state, m = compiled(state, batch)
    progs[name] = {"state": state, "compiled": compiled, "compile_s": compile_s, "loss": float(m["loss"])}
  times = {name: [] for name in progs}
  for _ in range(rounds):
    for name, p in progs.items():
      for _ in range(steps):
        t0 = time.perf_counter()
        p["state"], m = p["compiled"](p["state"], batch)
        jax.block_until_ready(m)
        times[name].append(time.perf_counter() - t0)
  med = {name: float(np.median(v)) for name, v in times.items()}
  return {"scale": scale, "batch": int(config.train.batch_size), "times_s": times, "median_s": med,
          "compile_s": {n: p["compile_s"] for n, p in progs.items()}, "loss": {n: p["loss"] for n, p in progs.items()},
          "ratio": med["reference"] / med["ours"]}


def main(argv: list[str]) -> int:
  p = _cli.ArgumentParser(prog="python -m experiments.benchmark train", description=__doc__.strip(),
    epilog="Examples:\n  python -m experiments.benchmark train\n  python -m experiments.benchmark train --scales=tiny --steps=5\n")
  p.add_argument("--scales", default="tiny,small", type=_cli.scale_list)
  p.add_argument("--steps", type=_cli.positive_int, default=3)
  p.add_argument("--reference", default="none", choices=("none",) + REFERENCES,
                 help="time the step against a reference step in the same worker (see above)")
  p.add_argument("--rounds", type=_cli.positive_int, default=4, help="with --reference: alternating rounds")
  p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
  a = p.parse_args(argv)
  if a.worker:
    if a.reference == "none":
      print(json.dumps(_worker(a.worker, a.steps)))
    else:
      print(json.dumps(_reference_worker(a.worker, a.steps, a.rounds, a.reference)))
    return 0
  if a.reference != "none":
    print(f"# the training step against --reference={a.reference}, {_measure.cpu_model()}")
    print("| scale | batch | program | compile | step median | min | first step's loss |")
    print("|---|---|---|---|---|---|---|")
    for scale in a.scales.split(","):
      r = _measure.run_worker("experiments.benchmarks.train", ["--worker", scale, "--steps", str(a.steps),
                                                               "--reference", a.reference, "--rounds", str(a.rounds)])
      for name in ("ours", "reference"):
        print(f"| {scale} | {r['batch']} | {name} | {r['compile_s'][name]:.1f} s | {r['median_s'][name]:.3f} s | "
              f"{min(r['times_s'][name]):.3f} s | {r['loss'][name]:.7g} |")
      print(f"{scale}: reference / ours {r['ratio']:.3f}x", flush=True)
    return 0
  print("| scale | batch | device | train samples/s | with data loading | step | compile + first step | peak memory |")
  print("| --- | --- | --- | --- | --- | --- | --- | --- |")
  for scale in a.scales.split(","):
    r = _measure.run_worker("experiments.benchmarks.train", ["--worker", scale, "--steps", str(a.steps)])
    print(f"| {scale} | {r['batch']} | {r['device']} x{r['num_devices']} | {r['samples_per_s']:.2f} | "
          f"{r['samples_per_s_with_data']:.2f} | {r['step_s']:.2f} s | {r['compile_and_first_step_s']:.1f} s | "
          f"{_measure.fmt_bytes(r['peak_rss_growth_bytes'])} |", flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main(sys.argv[1:]))
