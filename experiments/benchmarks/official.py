"""Ours against the official PyTorch code, in one invocation.

  python -m experiments.benchmark official --src=DIR [--python=PYTORCH_PYTHON] [--rounds=2]
      [--steps=3] [--batch=2] [--ddim-steps=5] [--cases=step,ddim] [--scale=paper_w16]
      [--min-available-gb=19] [--json=PATH]

DIR is the user's own checkout of the official code (github Darkdawner/Uni-Inter). Its
licence forbids copying it: `_official_worker.py` imports its classes from DIR (run under
--python, an interpreter with torch; default this one) and copies none of its code.

Every measurement runs in a fresh process; for each case the two sides alternate,
official then ours, --rounds times, so both see the same machine state. Cases:
  step  the paper_w16 training step at --batch: official = one iteration of the official loop
        (targets, noising, forward, loss, backward, Adam: `_official_worker.py`); ours =
        `train_step` with the config's defaults (the 'auto' switches resolved for this
        backend, nothing else set): UIV, targets, noising, forward, losses, backward, Adam, EMA.
  ddim  one batch-1 sample of --ddim-steps denoiser calls: official
        `Diffusion.sample_ddim_pred_x0_sum`, ours `diffusion.ddim_sample` (one jitted scan);
        per call = time / steps (DDIM's unit of work).
Each worker does one warm-up run (ours: after compiling, which is timed apart), then --steps
timed runs (min / median). Peak memory: each child's whole-process maximum resident set
(ru_maxrss from wait4), the same measure for both sides; for ours it includes compilation.
Before every official `step` child the free memory is checked (MemAvailable >=
--min-available-gb GiB, what `free -g` shows; its peak is ~16 GB at paper_w16 batch 2); that round's step case is
skipped otherwise (and the skip reported).

--scale tiny runs a 16^3, T = 16, width-16 shape on both sides: for a stand-in of the official
modules with the same interface (tests/test_official_benchmark.py), not for the real official
code, whose Gaussian targets are fixed at 48^3.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from experiments.benchmarks import _measure

MODULE = "experiments.benchmarks.official"
WORKER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_official_worker.py")
# (frames, grid, width of the official model) of each scale; ours: `programs.build(scale, ...)`
SCALES = {"paper_w16": (40, 48, 16), "tiny": (16, 16, 16)}


def _loadavg() -> str:
  try:
    with open("/proc/loadavg") as f:
      return " ".join(f.read().split()[:3])
  except OSError:
    return "?"


def available_bytes() -> int:
  with open("/proc/meminfo") as f:
    for line in f:
      if line.startswith("MemAvailable:"):
        return int(line.split()[1]) * 1024
  raise RuntimeError("MemAvailable not found in /proc/meminfo")


def run_child(cmd: list[str], env: dict | None = None) -> dict:
  """Runs cmd in a fresh process; returns its last JSON line plus its whole-process peak RSS
  (`maxrss_bytes`, from wait4), its wall time and the load average before / after."""
  full_env = dict(os.environ)
  full_env.update(env or {})
  load0 = _loadavg()
  t0 = time.perf_counter()
  with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
    proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, text=True, env=full_env)
    _, status, usage = os.wait4(proc.pid, 0)  # the child's own rusage: its peak RSS
    proc.returncode = rc = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    fo.seek(0)
    fe.seek(0)
    out, err = fo.read(), fe.read()
  if rc != 0:
    raise RuntimeError(f"{' '.join(cmd[:6])} ... failed ({rc}):\n{err[-3000:]}")
  lines = [l for l in out.strip().splitlines() if l.startswith("{")]
  if not lines:
    raise RuntimeError(f"{' '.join(cmd[:6])} ... printed no JSON result; stderr:\n{err[-2000:]}")
  r = json.loads(lines[-1])
  r["maxrss_bytes"] = usage.ru_maxrss * 1024  # Linux: kilobytes
  r.update(pid=proc.pid, wall_s=wall, load_before=load0, load_after=_loadavg())
  return r


# ---------------------------------------------------------------------- this implementation's side (worker)
def our_worker(case: str, scale: str, batch: int, steps: int, ddim_steps: int) -> dict:
  import jax
  from uniinter_jax.models import count_params
  from uniinter_jax.train import memory as memory_lib
  from experiments.benchmarks import programs
  if case == "ddim":
    batch = 1
  setup, config, impl = programs.build(scale, batch)
  out = {"side": "ours", "case": case, "batch": batch, "jax": jax.__version__, "backend": jax.default_backend(),
         "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""),
         "implementation": impl}
  if case == "step":
    state, b, compiled, out["compile_s"] = programs.step_program(setup, config, impl, batch)
    out["params"] = count_params(state.params)
    memory_lib.release_free_heap()  # as the trainer does (uniinter_jax.train.loop)
    holder = {"state": state}

    def run():
      holder["state"], metrics = compiled(holder["state"], b)
      return float(jax.block_until_ready(metrics)["loss"])
  else:
    out["compile_s"], sample = programs.ddim_program(setup, ddim_steps)
    memory_lib.release_free_heap()

    def run():
      return float(jax.block_until_ready(sample()).sum())
  t0 = time.perf_counter()
  out["first_value"] = run()
  out["first_s"] = time.perf_counter() - t0
  times = []
  for _ in range(steps):
    t0 = time.perf_counter()
    out["value"] = run()
    times.append(time.perf_counter() - t0)
  out.update(times_s=times, min_s=min(times), median_s=statistics.median(times))
  if case == "ddim":
    out["ddim_steps"] = ddim_steps
    out["per_call_s"] = out["median_s"] / ddim_steps
  return out


# ---------------------------------------------------------------------- report
def summarise(results: list[dict]) -> dict:
  """Per case: both sides' median over rounds of each run's median, min, the largest
  whole-process peak, compile time (ours), and the ratios official / ours."""
  out = {}
  for case in ("step", "ddim"):
    off = [r for r in results if r["case"] == case and r["side"] == "official"]
    ours = [r for r in results if r["case"] == case and r["side"] == "ours"]
    if not off or not ours:
      continue
    key = "per_call_s" if case == "ddim" else "median_s"
    o = {"median_s": statistics.median(r[key] for r in off), "min_s": min(r["min_s"] for r in off),
         "maxrss_bytes": max(r["maxrss_bytes"] for r in off), "runs": len(off)}
    u = {"median_s": statistics.median(r[key] for r in ours), "min_s": min(r["min_s"] for r in ours),
         "maxrss_bytes": max(r["maxrss_bytes"] for r in ours), "runs": len(ours),
         "compile_s": statistics.median(r["compile_s"] for r in ours)}
    if case == "ddim":
      steps = off[0]["ddim_steps"]
      o["min_s"] /= steps
      u["min_s"] /= ours[0]["ddim_steps"]
    out[case] = {"official": o, "ours": u, "time_ratio": o["median_s"] / u["median_s"],
                 "min_ratio": o["min_s"] / u["min_s"], "peak_ratio": o["maxrss_bytes"] / u["maxrss_bytes"]}
  return out


def markdown(summary: dict, meta: dict) -> str:
  lines = [f"official benchmark ({meta['date']}, {meta.get('cpu_model', '?')}, {meta.get('cpus', '?')} CPUs, "
           f"scale {meta['scale']}, {meta['rounds']} round(s) alternating "
           f"official / ours in fresh processes; load average {meta['load_before']} before, {meta['load_after']} after; "
           f"official: torch {meta.get('torch', '?')}, {meta.get('threads', '?')} threads; ours: jax {meta.get('jax', '?')}; "
           f"both: GLIBC_TUNABLES={meta.get('glibc_tunables') or '(none)'})",
           "| case | official median (min) | ours median (min) | time ratio (median) | official peak RSS | ours peak RSS "
           "| peak ratio | our compile |",
           "|---|---|---|---|---|---|---|---|"]
  names = {"step": f"training step, batch {meta['batch']}", "ddim": "denoiser call, batch 1 (DDIM step)"}
  for case, s in summary.items():
    o, u = s["official"], s["ours"]
    lines.append(f"| {names[case]} | {o['median_s']:.2f} s ({o['min_s']:.2f}) | {u['median_s']:.2f} s ({u['min_s']:.2f}) "
                 f"| {s['time_ratio']:.2f}x | {_measure.fmt_bytes(o['maxrss_bytes'])} | {_measure.fmt_bytes(u['maxrss_bytes'])} "
                 f"| {s['peak_ratio']:.2f}x | {u['compile_s']:.1f} s |")
  if meta.get("skipped"):
    lines.append(f"skipped (free memory): {'; '.join(meta['skipped'])}")
  return "\n".join(lines)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(prog="python -m experiments.benchmark official", description=__doc__.splitlines()[0])
  p.add_argument("--src", help="the user's checkout of the official Uni-Inter code")
  p.add_argument("--python", default=sys.executable, help="interpreter with torch for the official side")
  p.add_argument("--scale", default="paper_w16", choices=tuple(SCALES))
  p.add_argument("--cases", default="step,ddim")
  p.add_argument("--rounds", type=int, default=2)
  p.add_argument("--steps", type=int, default=3, help="timed runs per worker after one warm-up")
  p.add_argument("--batch", type=int, default=2)
  p.add_argument("--ddim-steps", type=int, default=5)
  p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
  p.add_argument("--min-available-gb", type=float, default=19.0,
                 help="free memory (GiB, as `free -g`) needed before each official training-step child (0: no check)")
  p.add_argument("--json", help="also write every record and the summary here")
  p.add_argument("--worker", metavar="CASE", help=argparse.SUPPRESS)
  a = p.parse_args(argv)
  if a.worker:
    print(json.dumps(our_worker(a.worker, a.scale, a.batch, a.steps, a.ddim_steps)))
    return 0
  if not a.src:
    p.error("--src: the official code's checkout is required (github Darkdawner/Uni-Inter)")
  if not os.path.isfile(os.path.join(a.src, "models", "UNet4D.py")):
    p.error(f"--src: expected the official Uni-Inter checkout (models/UNet4D.py), got {a.src!r}")
  cases = [c for c in a.cases.split(",") if c]
  if not cases or set(cases) - {"step", "ddim"}:
    p.error(f"--cases: expected a comma-separated subset of step,ddim, got {a.cases!r}")
  for name in ("rounds", "steps", "batch", "ddim_steps"):
    if getattr(a, name) < 1:
      p.error(f"--{name.replace('_', '-')}: expected >= 1, got {getattr(a, name)}")
  frames, grid, width = SCALES[a.scale]
  meta = {"date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "scale": a.scale,
          "rounds": a.rounds, "batch": a.batch, "load_before": _loadavg(), "cpus": os.cpu_count(),
          "cpu_model": _measure.cpu_model(),
          # both sides' workers inherit this process's environment (e.g. the huge-page tunable of
          # experiments/_glibc.py; UNIINTER_MALLOC_DEFAULTS=0 runs both without it)
          "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""), "xla_flags": os.environ.get("XLA_FLAGS", "")}
  common = ["--steps", str(a.steps), "--batch", str(a.batch), "--ddim-steps", str(a.ddim_steps)]
  results = []
  for r in range(a.rounds):
    for case in cases:
      if case == "step" and a.min_available_gb > 0:
        avail = available_bytes()
        if avail < a.min_available_gb * 2**30:
          print(f"# round {r}: step skipped: {avail / 2**30:.1f} GiB available, the official step needs >= "
                f"{a.min_available_gb} GiB (--min-available-gb)", flush=True)
          meta.setdefault("skipped", []).append(f"round {r} step: {avail / 2**30:.1f} GiB available")
          continue
      off_cmd = [a.python, WORKER, case, "--src", os.path.abspath(a.src), "--width", str(width), "--frames", str(frames),
                 "--grid", str(grid), "--threads", str(a.threads)] + common
      our_cmd = [sys.executable, "-m", MODULE, "--worker", case, "--scale", a.scale] + common
      for side, cmd in (("official", off_cmd), ("ours", our_cmd)):
        rec = run_child(cmd)
        rec["round"] = r
        results.append(rec)
        shown = {k: rec[k] for k in ("side", "case", "round", "min_s", "median_s", "maxrss_bytes", "compile_s",
                                     "per_call_s", "params", "load_before", "load_after") if k in rec}
        print("#", json.dumps(shown), flush=True)
  meta["load_after"] = _loadavg()
  for rec in results:
    if rec["side"] == "official":
      meta.update(torch=rec.get("torch"), threads=rec.get("threads"))
    else:
      meta.update(jax=rec.get("jax"), implementation=rec.get("implementation"))
  summary = summarise(results)
  print(markdown(summary, meta))
  if a.json:
    with open(a.json, "w") as f:
      json.dump({"meta": meta, "summary": summary, "records": results}, f, indent=2)
  return 0 if summary else 1


if __name__ == "__main__":
  sys.exit(main())
