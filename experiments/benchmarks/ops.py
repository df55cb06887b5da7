"""Benchmark of the core ops at the paper's sizes, against naive references.

`python -m experiments.benchmark ops [--batch 1] [--repeats 5]`

Cases (T = 40, K = 22, grid 48^3):
- uiv: one sample's UIV, per frame a partner of 10,475 points and an object of
  1,000 points, plus 50,000 static scene points. Reference: numpy, per-frame
  index computation and fancy-index writes in the official write order.
- heatmap: Gaussian heatmap targets + decoding for `--batch` samples. Reference:
  the official approach in numpy (coordinate meshgrids repeated per (b, t, k),
  squared distances, exp, normalise; decode through marginals and the grids).

Each case runs in a fresh worker process: peak memory is the growth of the
resident set during the first call (after compilation for JAX), and time is
the min / median of `--repeats` further calls. Ratios are reference / ours.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from experiments import _cli
from experiments.benchmarks import _measure

T, K, G = 40, 22, 48
N_PARTNER, N_OBJECT, N_SCENE = 10475, 1000, 50000
MODULE = "experiments.benchmarks.ops"


def _inputs(seed=0):
  rng = np.random.default_rng(seed)
  partner = rng.uniform(-1.0, 1.0, (T, N_PARTNER, 3)).astype(np.float32) * [0.4, 0.9, 0.3] + [0.0, 0.0, 1.0]
  obj = rng.uniform(-0.3, 0.3, (T, N_OBJECT, 3)).astype(np.float32) + [0.8, 0.0, 0.5]
  scene = rng.uniform(-3.0, 3.0, (N_SCENE, 3)).astype(np.float32) * [1.0, 0.4, 1.0]
  return partner.astype(np.float32), obj.astype(np.float32), scene.astype(np.float32)


def _joints(batch, seed=0):
  rng = np.random.default_rng(seed)
  return rng.uniform(-1.0, 1.0, (batch, T, K, 3)).astype(np.float32) * [1.5, 0.8, 1.5]


# -- references (numpy) ------------------------------------------------------------

def ref_uiv(partner, obj, scene):
  vs = np.array([0.10, 0.05, 0.10])
  mb = -24 * vs
  out = np.zeros((T, G, G, G, 3), np.float32)

  def idx(p):
    i = np.round((p - mb) / vs).astype(int)
    return i[np.all((i >= 0) & (i < G), axis=1)]

  for t in range(T):
    for pts, onehot in ((partner[t], (1, 0, 0)), (obj[t], (0, 1, 0))):
      v = idx(pts)
      out[t, v[:, 0], v[:, 1], v[:, 2]] = onehot
  v = idx(scene)
  out[:, v[:, 0], v[:, 1], v[:, 2]] = (0, 0, 1)
  return out


def ref_heatmap_decode(joints):
  vs = np.array([0.10, 0.05, 0.10], np.float32)
  mb = (-24 * vs).astype(np.float32)
  idx = ((joints - mb) / vs).astype(np.float32)
  B, Tn, N, _ = idx.shape
  ar = np.arange(G)
  gx, gy, gz = np.meshgrid(ar, ar, ar, indexing="ij")
  gx = np.tile(gx[None, None, None], (B, Tn, N, 1, 1, 1))
  gy = np.tile(gy[None, None, None], (B, Tn, N, 1, 1, 1))
  gz = np.tile(gz[None, None, None], (B, Tn, N, 1, 1, 1))
  d = ((gx - idx[..., 0, None, None, None]) ** 2 + (gy - idx[..., 1, None, None, None]) ** 2
       + (gz - idx[..., 2, None, None, None]) ** 2).astype(np.float32)
  h = np.exp(-d / (2 * 3.0 ** 2))
  h = h / (h.sum(axis=(3, 4, 5), keepdims=True) + 1e-8)
  x = (h.sum(axis=(4, 5)) * gx[:, :, :, :, 0, 0]).sum(-1)
  y = (h.sum(axis=(3, 5)) * gy[:, :, :, 0, :, 0]).sum(-1)
  z = (h.sum(axis=(3, 4)) * gz[:, :, :, 0, 0, :]).sum(-1)
  return h, np.stack([x, y, z], -1) * vs + mb


# -- workers ---------------------------------------------------------------------------

def worker(case: str, impl: str, batch: int, repeats: int) -> dict:
  if case == "uiv":
    args = _inputs()
    out_bytes = T * G ** 3 * 3 * 4
    if impl == "ref":
      fn = lambda: ref_uiv(*args)  # noqa: E731
    else:
      import jax
      from uniinter_jax import Grid, uiv
      grid = Grid.paper()
      dev = [jax.device_put(a) for a in args]
      compiled = jax.jit(lambda h, o, s: uiv.build_uiv(grid, human=h, object=o, scene=s)).lower(*dev).compile()
      fn = lambda: compiled(*dev).block_until_ready()  # noqa: E731
  elif case == "heatmap":
    joints = _joints(batch)
    out_bytes = batch * T * K * G ** 3 * 4
    if impl == "ref":
      fn = lambda: ref_heatmap_decode(joints)  # noqa: E731
    else:
      import jax
      from uniinter_jax import Grid, heatmap
      grid = Grid.paper()
      j = jax.device_put(joints)

      def f(x):
        h = heatmap.gaussian_heatmap(x, grid, 3.0)
        return h, heatmap.decode(h, grid)

      compiled = jax.jit(f).lower(j).compile()
      fn = lambda: jax.block_until_ready(compiled(j))  # noqa: E731
  else:
    raise ValueError(f"case: expected 'uiv' or 'heatmap', got {case!r}")
  first_s, peak = _measure.peak_growth_bytes(fn)
  res = _measure.timings(fn, repeats)
  res.update(first_s=first_s, peak_bytes=peak, output_bytes=out_bytes)
  return res


def check_agreement(batch: int) -> dict:
  """Ours equals the references (UIV exactly; heatmaps and decode to float tolerance)."""
  import jax.numpy as jnp
  from uniinter_jax import Grid, heatmap, uiv
  grid = Grid.paper()
  args = _inputs()
  ours = np.asarray(uiv.build_uiv(grid, human=args[0], object=args[1], scene=args[2]))
  uiv_mismatch = int(np.sum(ours != ref_uiv(*args)))
  j = _joints(1)[:, :4]
  h = np.asarray(heatmap.gaussian_heatmap(jnp.asarray(j), grid))
  d = np.asarray(heatmap.decode(jnp.asarray(h), grid))
  rh, rd = ref_heatmap_decode(j)
  return {"uiv_mismatched_voxels": uiv_mismatch, "heatmap_max_abs_diff": float(np.abs(h - rh).max()),
          "decode_max_abs_diff_m": float(np.abs(d - rd).max())}


def main(argv=None) -> int:
  p = _cli.ArgumentParser(prog="python -m experiments.benchmark ops", description=__doc__.strip(),
    epilog="Examples:\n  python -m experiments.benchmark ops\n  python -m experiments.benchmark ops --batch=4 --repeats=3\n")
  p.add_argument("--batch", type=int, default=1, help="samples for the heatmap case (reference included)")
  p.add_argument("--our-batches", type=str, default="1,4", help="extra batch sizes for ours only")
  p.add_argument("--repeats", type=_cli.positive_int, default=5)
  p.add_argument("--worker", nargs=2, metavar=("CASE", "IMPL"), help=argparse.SUPPRESS)
  a = p.parse_args(argv)
  if a.worker:
    print(json.dumps(worker(a.worker[0], a.worker[1], a.batch, a.repeats)))
    return 0

  def run(case, impl, batch):
    return _measure.run_worker(MODULE, ["--worker", case, impl, "--batch", str(batch), "--repeats", str(a.repeats)])

  print(f"ops benchmark: T={T}, K={K}, grid {G}^3; UIV of {N_PARTNER} partner + {N_OBJECT} object points per frame"
        f" and {N_SCENE} scene points; min / median of {a.repeats} runs; peak = RSS growth in a fresh process")
  agree = check_agreement(a.batch)
  print("agreement with the references:", json.dumps(agree))
  rows = []
  for case, batch in (("uiv", 1), ("heatmap", a.batch)):
    ref, ours = run(case, "ref", batch), run(case, "ours", batch)
    rows.append((case, batch, ref, ours))
  extra = [int(b) for b in a.our_batches.split(",") if b and int(b) != a.batch]
  print()
  print("| case | batch | reference min / median | ours min / median | speed-up (median) | reference peak | ours peak | output size | peak ratio |")
  print("|---|---|---|---|---|---|---|---|---|")
  for case, batch, ref, ours in rows:
    print(f"| {case} | {batch} | {ref['min_s']:.3f} / {ref['median_s']:.3f} s | {ours['min_s']:.4f} / {ours['median_s']:.4f} s"
          f" | {ref['median_s'] / ours['median_s']:.1f}x | {_measure.fmt_bytes(ref['peak_bytes'])}"
          f" | {_measure.fmt_bytes(ours['peak_bytes'])} | {_measure.fmt_bytes(ours['output_bytes'])}"
          f" | {ref['peak_bytes'] / max(ours['peak_bytes'], 1):.1f}x |")
  for b in extra:
    ours = run("heatmap", "ours", b)
    print(f"| heatmap (ours only) | {b} | - | {ours['min_s']:.4f} / {ours['median_s']:.4f} s | - | - "
          f"| {_measure.fmt_bytes(ours['peak_bytes'])} | {_measure.fmt_bytes(ours['output_bytes'])} | - |")
  return 0


if __name__ == "__main__":
  sys.exit(main())
