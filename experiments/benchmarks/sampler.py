"""The sampler's denoiser output against its reference, alternating in one process.

`python -m experiments.benchmark sampler [--scale=tiny] [--batch=8] [--ddim-steps=5] [--eta=E] [--rounds=6]
[--workdir=RUN] [--reference=logits|looped-taps|transposed-noise|chunk [--reference-batch=32]]`

Both programs are one DDIM sample through `generate.sample_joints` (`programs.ddim_program`),
the config's own model and sampler at the scale (tiny: the recipe's jointwise skip with the
mixture blend, 5 steps at eta 1), with the initial parameters, or `--workdir`'s run (its config,
its sampler and its EMA weights: logits as trained, where the initial U-Net's are constant).
**ours**: the Denoiser returns each channel's distribution over the voxels
(`models.skip.mixture_probabilities` for the mixture, without out_conv's bias).
**reference** (`--reference=logits`, the default): the Denoiser returns the logits and the
sampler takes their softmax (`make_denoise_fn(..., softmax_of_logits=True)`);
`--reference=looped-taps`: ours with the convolutions' tap sums in a loop over the taps
(`models.layers.looped_taps`, the training step's form) instead of one fusion;
`--reference=transposed-noise`: ours with the hash noise drawn unfolded, then folded
(`diffusion.transposed_draws`), instead of in the folded layout directly;
`--reference=chunk`: `Generator.sample` itself (evaluate's and the probe's path, every pair its
own key) on `--reference-batch` (window, sample) pairs of the config's first task's test windows
(4 windows, official start, `--reference-batch / 4` samples each), drawn by ours in calls of
`--batch` pairs and by the reference in one call of them all. The rounds
alternate the two, so a phase of the machine slows both alike; the ratio is reference / ours of
the medians, and the joints of the two samples are compared.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time

import numpy as np

from experiments.benchmarks import _measure, programs


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="python -m experiments.benchmark sampler", description=__doc__.splitlines()[0])
  p.add_argument("--scale", default="tiny", choices=tuple(programs.SCALES))
  p.add_argument("--batch", type=int, default=None,
                 help="(window, sample) pairs per call (default: evaluate's --chunk, generate.DEFAULT_CHUNK)")
  p.add_argument("--reference-batch", type=int, default=32,
                 help="--reference=chunk: the pairs, all in the reference's one call (a multiple of 4)")
  p.add_argument("--ddim-steps", type=int, default=None, help="denoiser calls (default: the config's sampler)")
  p.add_argument("--eta", type=float, default=None, help="DDIM eta (default: the config's sampler)")
  p.add_argument("--rounds", type=int, default=6, help="timed runs of each program, alternating, after one warm-up")
  p.add_argument("--workdir", help="a trained run: its config and weights (--scale is then the run's)")
  p.add_argument("--reference", default="logits", choices=("logits", "looped-taps", "transposed-noise", "chunk"),
                 help="what ours is timed against (see above)")
  p.add_argument("--json", help="also write the figures here")
  args = p.parse_args(argv)
  if args.batch is None:
    from uniinter_jax.generate import DEFAULT_CHUNK
    args.batch = DEFAULT_CHUNK
  if args.batch < 1 or args.rounds < 1:
    p.error(f"--batch and --rounds: expected >= 1, got {args.batch} and {args.rounds}")
  if args.reference == "chunk" and (args.reference_batch < 4 or args.reference_batch % 4):
    p.error(f"--reference-batch: expected a positive multiple of 4, got {args.reference_batch}")
  variables = None
  if args.workdir:
    from experiments import _cli
    from uniinter_jax.generate import Generator
    gen = Generator.from_workdir(args.workdir)
    setup, variables, args.scale = gen.setup, gen.variables, f"{args.workdir} ({gen.config.scale})"
    steps, eta = _cli.sampler_settings(args.workdir, args.ddim_steps, args.eta)
  else:
    setup, config, _ = programs.build(args.scale, args.batch)
    steps = int(config.sampling.num_steps) if args.ddim_steps is None else args.ddim_steps
    eta = float(config.sampling.eta) if args.eta is None else args.eta
  from uniinter_jax import diffusion
  from uniinter_jax.models import layers
  progs = {}
  if args.reference == "chunk":
    if not args.workdir:  # the scale's config (synthetic data, hash text features), initial weights
      import jax
      from uniinter_jax.generate import Generator
      from uniinter_jax.models import init_params
      gen = Generator(config, init_params(setup.model, jax.random.key(0)))
    progs = _chunk_programs(args, gen, steps, eta)
  else:
    for name in ("ours", "reference"):
      logits = name == "reference" and args.reference == "logits"
      contexts = {"looped-taps": layers.looped_taps, "transposed-noise": diffusion.transposed_draws}
      use = contexts.get(args.reference) if name == "reference" else None
      with use() if use else contextlib.nullcontext():
        compile_s, run, compiled = programs.ddim_program(setup, steps, return_compiled=True, batch=args.batch,
                                                         eta=eta, softmax_of_logits=logits, variables=variables)
      progs[name] = (compile_s, run, np.asarray(run()))  # the warm-up's joints
  times = {name: [] for name in progs}
  for _ in range(args.rounds):
    for name, (_, run, _) in progs.items():
      t0 = time.perf_counter()
      run()
      times[name].append(time.perf_counter() - t0)
  med = {name: float(np.median(v)) for name, v in times.items()}
  diff = float(np.max(np.abs(progs["ours"][2] - progs["reference"][2])))
  cpu = _measure.cpu_model()
  ref = f"{args.reference} ({args.reference_batch} pairs)" if args.reference == "chunk" else args.reference
  print(f"# {args.scale} DDIM sample of {steps} denoiser calls at eta {eta:g}, batch {args.batch}, "
        f"reference {ref}, {cpu}")
  first = "warm-up (compile included)" if args.reference == "chunk" else "compile"
  print(f"| program | {first} | median | min | runs |")
  print("|---|---|---|---|---|")
  for name, v in times.items():
    print(f"| {name} | {progs[name][0]:.1f} s | {med[name]:.3f} s | {min(v):.3f} s | "
          f"{', '.join(f'{x:.2f}' for x in v)} |")
  print(f"reference / ours: {med['reference'] / med['ours']:.2f}x; joints differ by at most {diff:.2e} m")
  if args.json:
    with open(args.json, "w") as f:
      json.dump({"scale": args.scale, "reference": args.reference, "batch": args.batch,
                 "reference_batch": args.reference_batch if args.reference == "chunk" else None, "ddim_steps": steps,
                 "eta": eta, "cpu_model": cpu,
                 "times_s": times, "median_s": med, "compile_s": {n: v[0] for n, v in progs.items()},
                 "ratio": med["reference"] / med["ours"], "max_joint_diff_m": diff}, f, indent=1)
  return 0


def _chunk_programs(args, gen, steps: int, eta: float) -> dict:
  """{"ours" / "reference": (warm-up seconds, compile included; run; the warm-up's joints)}:
  `gen`'s `Generator.sample` of the same pairs in calls of `--batch` pairs, and in one call of
  `--reference-batch`."""
  import jax
  from uniinter_jax.eval import report
  from uniinter_jax.generate import Generator
  task = report.default_tasks(gen.config)[0]
  batch = gen.prepare(report.task_samples(gen.config, task, "test", 4))
  if len(batch["name"]) != 4:
    raise ValueError(f"--reference=chunk: the {task} test split has {len(batch['name'])} sequences, expected >= 4")
  out = {}
  for name, chunk in (("ours", args.batch), ("reference", args.reference_batch)):
    g = Generator(gen.config, gen.variables, step=gen.step, chunk=chunk)

    def run(g=g):
      return g.sample(batch, jax.random.key(1), num_samples=args.reference_batch // 4, num_steps=steps, eta=eta)
    t0 = time.perf_counter()
    joints = run()  # compiles, then samples: the warm-up
    out[name] = (time.perf_counter() - t0, run, joints)
  return out


if __name__ == "__main__":
  sys.exit(main())
