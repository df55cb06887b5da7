"""The training step (or a DDIM sample) against its matrix-product floor on this machine, in one run.

`python -m experiments.benchmark floor [--case step|ddim] [--scale paper_w16|tiny] [--batch N] [--steps 3]`

1. Compiles the real training step (the `official` benchmark's build: the unified config at the
   scale, the config's `auto` switches), or with `--case ddim` the `official` benchmark's DDIM
   sample of `--ddim-steps` denoiser calls at `--eta` (default: the scale's config.sampling),
   and reads its optimised HLO (`compiled.as_text()`).
2. Counts every matrix product in it (`dot`, also inside fusions and loop bodies), multiplying
   by the known trip counts of the enclosing while loops (`matmul_records`). Convolution ops
   (the faithful `conv_impl="xla"` path) are counted too, but not timed.
3. Times each distinct product shape on its own (`lax.dot_general`, same operand shapes and
   dimension numbers, jitted, best of `--repeats`): the GEMM floor is the sum over the program's
   products of count x that time. This is the time the step would take if it did nothing but
   its matrix products, each at the rate this machine's XLA:CPU reaches on that shape alone.
4. Times the program itself (one warm-up, then `--steps` runs) and prints program / floor, the
   time that is not matrix products (for DDIM also per denoiser call), and the products by
   total time.
5. Profiles `--split-runs` more runs and splits the thunks' own time by the source that made
   them (`split.split`: the joint-wise skip, the convolutions' gathers and scatters, GroupNorm,
   the softmax, noising, the loss, the optimizer, zero fills, ...), where to look for the time
   that is not matrix products.

Operand layouts inside the program may differ from the stand-alone products', so a product
inside the step can run slower or faster than its stand-alone time; the floor is an estimate
at the machine's own rates, measured in the same run, not a bound proved. docs/benchmarks.md,
"Full training step", records the figures.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import sys
import time
from collections import Counter, defaultdict

from experiments.benchmarks import _measure
from experiments.benchmarks import split as split_lib

_HEADER = re.compile(r"^(ENTRY )?%?([\w.\-]+) \(")
_DEF = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = (\w+)\[([\d,]*)\]")
_OP = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = \S+ ([\w\-]+)\(")   # array-shaped ops (dot, convolution)
_WHILE = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*? while\(")       # tuple-shaped
_DTYPES = {"f32": "float32", "bf16": "bfloat16", "f16": "float16", "f64": "float64"}


def _computations(text: str) -> tuple[dict, str]:
  """{computation name: its instruction lines} and the entry computation's name."""
  comps, cur, entry = {}, None, None
  for line in text.split("\n"):
    if not line.startswith(" ") and line.rstrip().endswith("{"):
      m = _HEADER.match(line)
      if m:
        cur = m.group(2)
        comps[cur] = []
        if m.group(1):
          entry = cur
        continue
    if cur is not None and line.startswith(" "):
      comps[cur].append(line)
  if entry is None:
    raise ValueError("hlo text: no ENTRY computation found (expected the text of an HLO module)")
  return comps, entry


def _multiplicities(comps: dict, entry: str) -> tuple[Counter, list]:
  """How many times each computation runs per call of the entry (while bodies by their known
  trip count, conditions one more; fusions and calls once; every branch of a conditional
  once, as if each ran: an upper bound there), and the while ops without a known trip count
  (their bodies counted once)."""
  edges, unknown = defaultdict(list), []
  for name, lines in comps.items():
    for line in lines:
      op = _WHILE.match(line)
      if op:
        body = re.search(r"body=%?([\w.\-]+)", line).group(1)
        trip = re.search(r'"known_trip_count":\{"n":"(\d+)"', line)
        if trip is None:
          unknown.append(op.group(1))
        edges[name].append((body, int(trip.group(1)) if trip else 1))
        cond = re.search(r"condition=%?([\w.\-]+)", line)
        if cond:
          edges[name].append((cond.group(1), int(trip.group(1)) + 1 if trip else 1))
        continue
      for m in re.finditer(r"(?:calls|to_apply)=%?([\w.\-]+)", line):
        edges[name].append((m.group(1), 1))
      branches = re.search(r"branch_computations=\{([^}]*)\}", line)
      if branches:
        edges[name] += [(b.strip().lstrip("%"), 1) for b in branches.group(1).split(",") if b.strip()]
  mult = Counter()

  def walk(name, k):
    mult[name] += k
    for child, n in edges.get(name, ()):
      walk(child, k * n)

  walk(entry, 1)
  return mult, unknown


def _dims(line: str, key: str) -> tuple[int, ...]:
  m = re.search(key + r"=\{([\d,]*)\}", line)
  return tuple(int(d) for d in m.group(1).split(",") if d) if m else ()


def matmul_records(text: str) -> tuple[list[dict], list]:
  """The matrix products and convolutions of an optimised HLO module's text.

  Returns (records, while ops without a known trip count). Each record: name, computation,
  op ("dot" / "convolution"), dtype, lhs and rhs shapes, contracting and batch dimensions
  (dots), count (runs per call of the module) and flops (per run: 2 x output elements x
  contracted size).
  """
  comps, entry = _computations(text)
  mult, unknown = _multiplicities(comps, entry)
  records = []
  for comp, lines in comps.items():
    if mult[comp] == 0:
      continue
    shapes = {}
    for line in lines:
      d = _DEF.match(line)
      if d:
        shapes[d.group(1)] = (d.group(2), tuple(int(x) for x in d.group(3).split(",") if x))
    for line in lines:
      op = _OP.match(line)
      if not op or op.group(2) not in ("dot", "convolution"):
        continue
      name, kind = op.group(1), op.group(2)
      dtype, out = shapes[name]
      args = re.search(kind + r"\(([^)]*)\)", line).group(1)
      lhs_name, rhs_name = re.findall(r"%([\w.\-]+)", args)[:2]
      lhs, rhs = shapes[lhs_name][1], shapes[rhs_name][1]
      rec = {"name": name, "computation": comp, "op": kind, "dtype": dtype, "lhs": lhs, "rhs": rhs, "out": out,
             "count": mult[comp]}
      if kind == "dot":
        rec["lhs_contracting"] = _dims(line, "lhs_contracting_dims")
        rec["rhs_contracting"] = _dims(line, "rhs_contracting_dims")
        rec["lhs_batch"] = _dims(line, "lhs_batch_dims")
        rec["rhs_batch"] = _dims(line, "rhs_batch_dims")
        contracted = math.prod(lhs[d] for d in rec["lhs_contracting"])
      else:
        labels = re.search(r"dim_labels=\w+_(\w+)->", line).group(1)
        window = re.search(r"window=\{size=([\dx]+)", line)
        contracted = rhs[labels.index("i")] * (math.prod(int(s) for s in window.group(1).split("x")) if window else 1)
      rec["flops"] = 2 * math.prod(out) * contracted
      records.append(rec)
  return records, unknown


def _shape_key(rec: dict) -> tuple:
  return (rec["dtype"], rec["lhs"], rec["rhs"], rec["lhs_contracting"], rec["rhs_contracting"], rec["lhs_batch"],
          rec["rhs_batch"])


def time_product(key: tuple, repeats: int, flops: int | None = None) -> float:
  """Best-of-`repeats` seconds of one stand-alone `lax.dot_general` of this shape.

  With `flops` (one product's), a small product runs n times in one jitted `fori_loop` (n up
  to 64 while n x flops <= 25 GFLOP; each iteration writes the loop index into one element of
  the left operand, so no iteration can be hoisted or dropped), and the time is divided by n:
  the dispatch of a call (a few hundred microseconds) is not charged to each product, and the
  operands stay in cache between products, as a loop body's tiles do inside the step."""
  import jax
  import jax.numpy as jnp
  import numpy as np
  dtype, lhs, rhs, lc, rc, lb, rb = key
  if dtype not in _DTYPES:
    raise ValueError(f"time_product: expected a floating dtype {tuple(_DTYPES)}, got {dtype!r}")
  dtype = _DTYPES[dtype]
  n = 1 if not flops else max(1, min(64, int(25e9 // flops)))
  rng = np.random.default_rng(0)
  a = jnp.asarray(rng.standard_normal(lhs, np.float32), dtype)
  b = jnp.asarray(rng.standard_normal(rhs, np.float32), dtype)
  dot = lambda x, y: jax.lax.dot_general(x, y, ((lc, rc), (lb, rb)))  # noqa: E731

  def repeated(x, y):  # y an argument, not a constant baked into the program
    if n == 1:
      return dot(x, y)

    def body(i, carry):
      x, _ = carry
      x = jax.lax.dynamic_update_slice(x, jnp.full((1,) * x.ndim, i, x.dtype), (0,) * x.ndim)
      return x, dot(x, y)

    return jax.lax.fori_loop(0, n, body, (x, jnp.zeros(jax.eval_shape(dot, x, y).shape, x.dtype)))[1]

  fn = jax.jit(repeated)
  jax.block_until_ready(fn(a, b))
  best = math.inf
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(a, b))
    best = min(best, time.perf_counter() - t0)
  return best / n


def floor_table(records: list[dict], repeats: int) -> list[dict]:
  """Products grouped by shape, each timed alone: rows with count, GFLOP, seconds per call and
  in total (count x per call), and the rate; sorted by total time."""
  groups = defaultdict(list)
  for rec in records:
    if rec["op"] == "dot":
      groups[_shape_key(rec)].append(rec)
  rows = []
  for key, recs in groups.items():
    per_call = time_product(key, repeats, recs[0]["flops"])
    count = sum(r["count"] for r in recs)
    flops = sum(r["flops"] * r["count"] for r in recs)
    rows.append({"lhs": list(key[1]), "rhs": list(key[2]), "contracting": [list(key[3]), list(key[4])],
                 "batch": [list(key[5]), list(key[6])], "dtype": key[0], "count": count, "gflop": flops / 1e9,
                 "per_call_s": per_call, "total_s": per_call * count,
                 "gflops_per_s": flops / count / per_call / 1e9})
  rows.sort(key=lambda r: -r["total_s"])
  return rows


def _program(a):
  """(label, compile seconds, compiled program, run() -> seconds of one run, denoiser calls per
  run, implementation): the training step (one run = one step) or one DDIM sample of
  --ddim-steps denoiser calls (one run = a sample; per call = per sample / --ddim-steps)."""
  import jax
  from experiments.benchmarks import programs
  if a.case == "ddim":
    setup, config, impl = programs.build(a.scale, a.batch)
    if a.eta is None:  # the scale's own sampler (config.sampling: the tiny recipe's eta 1, the paper's 0)
      a.eta = float(config.sampling.eta)
    compile_s, sample, compiled = programs.ddim_program(setup, a.ddim_steps, return_compiled=True, batch=a.batch,
                                                        eta=a.eta)

    def run():
      t0 = time.perf_counter()
      sample()
      return time.perf_counter() - t0

    return f"DDIM sample of {a.ddim_steps} denoiser calls at eta {a.eta:g}, batch {a.batch}", compile_s, compiled, run, a.ddim_steps, impl
  setup, config, impl = programs.build(a.scale, a.batch)
  state, batch, compiled, compile_s = programs.step_program(setup, config, impl, a.batch)
  holder = {"state": state}

  def run():
    t0 = time.perf_counter()
    holder["state"], metrics = compiled(holder["state"], batch)
    jax.block_until_ready(metrics)
    return time.perf_counter() - t0

  return f"training step, batch {a.batch}", compile_s, compiled, run, 1, impl


DEFAULT_BATCH = {("step", "paper_w16"): 2, ("ddim", "paper_w16"): 1, ("step", "tiny"): 4, ("ddim", "tiny"): 8}


def _print_split(profile: dict, per: int) -> None:
  """The profiled split of the thunks' time (`split.split`), per run (and per denoiser call)."""
  total = sum(profile["groups"].values())
  unit = f" per run{'' if per == 1 else f' ({per} denoiser calls)'}"
  print(f"\nsplit of the thunks' own time{unit}, profiled ({len(profile['groups'])} groups; under the profiler a run "
        f"took {profile['wall_s']:.2f} s, no thunk ran for {profile['dispatch_s']:.2f} s of it: dispatch, and matrix "
        "products that run on the GEMM threads outside any thunk's span)")
  print("\n| group | thunk seconds | share |\n|---|---|---|")
  for name, s in profile["groups"].items():
    print(f"| {name} | {s:.3f} | {s / total:.0%} |")


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="python -m experiments.benchmark floor", description=__doc__.splitlines()[0])
  p.add_argument("--case", default="step", choices=("step", "ddim"),
                 help="the training step, or one DDIM sample (figures per denoiser call)")
  p.add_argument("--scale", default="paper_w16", choices=("paper_w16", "tiny"))
  p.add_argument("--batch", type=int, default=None,
                 help="training batch, or the DDIM case's (window, sample) pairs per call (default: paper_w16 2 "
                      "and 1; tiny 4, the recipe's batch, and 8, evaluate's --chunk)")
  p.add_argument("--ddim-steps", type=int, default=5, help="denoiser calls of the DDIM sample")
  p.add_argument("--eta", type=float, default=None,
                 help="the DDIM sample's eta (default: the scale's config.sampling, tiny 1, paper_w16 0)")
  p.add_argument("--steps", type=int, default=3, help="timed runs (steps, or samples) after one warm-up")
  p.add_argument("--repeats", type=int, default=3, help="stand-alone runs per product shape (best taken)")
  p.add_argument("--top", type=int, default=12, help="product shapes listed")
  p.add_argument("--split-runs", type=int, default=3,
                 help="profiled runs for the split of the time that is not matrix products (0: no split)")
  p.add_argument("--json", help="also write the figures here")
  a = p.parse_args(argv)
  if a.batch is None:
    a.batch = DEFAULT_BATCH[(a.case, a.scale)]
  if a.eta is not None and a.eta < 0:
    p.error(f"--eta: expected >= 0, got {a.eta}")
  if a.eta is not None and a.case != "ddim":
    p.error(f"--eta: sets the DDIM sample's eta, which --case={a.case} does not draw; use --case=ddim")
  if a.split_runs < 0:
    p.error(f"--split-runs: expected >= 0, got {a.split_runs}")
  for name in ("batch", "ddim_steps", "steps", "repeats"):
    if getattr(a, name) < 1:
      p.error(f"--{name.replace('_', '-')}: expected >= 1, got {getattr(a, name)}")
  import jax
  from uniinter_jax.train import memory as memory_lib
  label, compile_s, compiled, run, per, impl = _program(a)
  records, unknown = matmul_records(compiled.as_text())
  memory_lib.release_free_heap()
  run()  # warm-up
  times = [run() for _ in range(a.steps)]
  median_s = statistics.median(times)
  profile = split_lib.split(compiled, run, a.split_runs) if a.split_runs else None
  del compiled, run
  rows = floor_table(records, a.repeats)
  floor_s = sum(r["total_s"] for r in rows)
  dot_gflop = sum(r["gflop"] for r in rows)
  conv_gflop = sum(r["flops"] * r["count"] for r in records if r["op"] == "convolution") / 1e9
  cpu = _measure.cpu_model()
  out = {"case": a.case, "scale": a.scale, "batch": a.batch, "backend": jax.default_backend(),
         "cpu_model": cpu, "implementation": impl, "compile_s": compile_s, "times_s": times, "median_s": median_s,
         "matmul_gflop": dot_gflop, "conv_gflop_untimed": conv_gflop, "gemm_floor_s": floor_s,
         "loops_without_trip_count": unknown, "products": rows}
  if a.case == "ddim":
    out.update(ddim_steps=a.ddim_steps, eta=a.eta, per_call_s=median_s / per, floor_per_call_s=floor_s / per,
               matmul_gflop_per_call=dot_gflop / per)
  print(f"# {a.scale} {label}, {jax.default_backend()} ({cpu}): compile {compile_s:.1f} s")
  print(f"median {median_s:.2f} s ({', '.join(f'{t:.2f}' for t in times)}); matrix products "
        f"{dot_gflop:.1f} GFLOP in {sum(r['count'] for r in rows)} calls of {len(rows)} shapes")
  print(f"GEMM floor (each product at its stand-alone time) {floor_s:.2f} s = {dot_gflop / floor_s:.0f} GFLOP/s; "
        f"program / floor {median_s / floor_s:.2f}x; not matrix products {median_s - floor_s:.2f} s")
  if a.case == "ddim":
    print(f"per denoiser call: {median_s / per:.3f} s, floor {floor_s / per:.3f} s, "
          f"{dot_gflop / per:.1f} GFLOP")
  if conv_gflop:
    print(f"convolution ops (not timed): {conv_gflop:.1f} GFLOP")
  if unknown:
    print(f"while loops without a known trip count (counted once): {len(unknown)}")
  print("\n| lhs | rhs | contracting | count | GFLOP | alone, each | total | GFLOP/s |\n|---|---|---|---|---|---|---|---|")
  for r in rows[:a.top]:
    print(f"| {r['lhs']} | {r['rhs']} | {r['contracting'][0]} x {r['contracting'][1]} | {r['count']} | "
          f"{r['gflop']:.1f} | {r['per_call_s'] * 1e3:.2f} ms | {r['total_s']:.3f} s | {r['gflops_per_s']:.0f} |")
  if profile:
    out["split"] = profile
    _print_split(profile, per)
  if a.json:
    with open(a.json, "w") as f:
      json.dump(out, f, indent=2)
  return 0


if __name__ == "__main__":
  sys.exit(main())
