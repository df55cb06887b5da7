"""Demo of the core ops on a generated interaction, at the paper's sizes.

`python -m experiments.demo` builds a UIV (a partner, a carried box, a static
floor and table) and the heatmap targets of a walking subject, decodes them
back and prints shapes, occupancy and decode error.
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from uniinter_jax import Grid, heatmap, losses, uiv
from uniinter_jax import skeleton as sk
from uniinter_jax.grid import sequence_origin, to_grid_frame


def generated_interaction(num_frames: int, seed: int):
  """A subject walking towards a partner while a box moves past: world metres, y up."""
  rng = np.random.default_rng(seed)
  t = np.arange(num_frames, dtype=np.float32)
  rest = sk.rest_pose()
  subject = rest[None] + np.stack([0 * t, 0 * t, 0.03 * t], -1)[:, None]
  swing = 0.15 * np.sin(2 * np.pi * t / 30.0)
  for side, sign in ((sk.LEFT_WRIST, 1.0), (sk.RIGHT_WRIST, -1.0)):
    subject[:, side, 2] += sign * swing
  partner = rest[None] @ np.diag([-1, 1, -1]).astype(np.float32) + np.array([0.2, 0.0, 1.6], np.float32)
  partner = np.repeat(partner, num_frames, 0)
  # The partner's body surface: points around each joint (a stand-in for SMPL vertices).
  body = (partner[:, :, None, :] + 0.08 * rng.normal(size=(num_frames, 22, 40, 3))).reshape(num_frames, -1, 3)
  box = trimesh.creation.box(extents=(0.4, 0.3, 0.3)).sample(1000, seed=seed).astype(np.float32)
  box_path = np.stack([1.0 - 0.04 * t, 0.8 + 0 * t, 1.0 + 0 * t], -1)
  box_pts = uiv.pose_points(box, np.tile(np.eye(3, dtype=np.float32), (num_frames, 1, 1)), box_path)
  floor = np.stack(np.meshgrid(np.linspace(-3, 3, 120), [0.0], np.linspace(-3, 3, 120)), -1).reshape(-1, 3)
  table = trimesh.creation.box(extents=(1.0, 0.75, 0.6)).sample(4000, seed=seed + 1) + [-1.2, 0.375, 1.5]
  scene = np.concatenate([floor, table]).astype(np.float32)
  return subject.astype(np.float32), body.astype(np.float32), np.asarray(box_pts), scene


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--frames", type=int, default=40)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--sigma", type=float, default=3.0)
  args = parser.parse_args(argv)

  grid = Grid.paper()
  subject, partner, box, scene = generated_interaction(args.frames, args.seed)
  origin = sequence_origin(subject)
  subject, partner, box, scene = (np.asarray(to_grid_frame(x, origin)) for x in (subject, partner, box, scene))

  build = jax.jit(lambda h, o, s: uiv.build_uiv(grid, human=h, object=o, scene=s))
  targets = jax.jit(lambda j: heatmap.gaussian_heatmap(j, grid, args.sigma))
  decode = jax.jit(lambda h: heatmap.decode(h, grid))

  t0 = time.perf_counter()
  volume = jax.block_until_ready(build(partner, box, scene))
  t1 = time.perf_counter()
  target = jax.block_until_ready(targets(subject))
  joints = jax.block_until_ready(decode(target))
  t2 = time.perf_counter()
  mask = heatmap.valid_mask(subject, grid)
  err = np.linalg.norm(np.asarray(joints) - subject, axis=-1)
  loss, terms = losses.total(joints, subject, grid, pred_heatmap=target, target_heatmap=target, mask=mask)

  print(f"grid {grid.shape} voxels {grid.voxel_size} m, min_bound {grid.min_bound} m")
  print(f"UIV {tuple(volume.shape)}: occupied voxels per frame "
        + ", ".join(f"{n} {float(volume[..., c].sum()) / args.frames:.0f}" for c, n in enumerate(uiv.CHANNEL_NAMES))
        + f"  ({t1 - t0:.2f} s incl. compile)")
  print(f"heatmap targets {tuple(target.shape)}, sums per (t, k) in "
        f"[{float(target.sum((-3, -2, -1)).min()):.6f}, {float(target.sum((-3, -2, -1)).max()):.6f}]"
        f"  ({t2 - t1:.2f} s incl. compile)")
  print(f"valid joints {int(mask.sum())}/{mask.size}; decode error: mean {1000 * err[np.asarray(mask)].mean():.2f} mm, "
        f"max {1000 * err[np.asarray(mask)].max():.2f} mm (border bias on the feet; see docs/architecture.md)")
  print(f"loss of the targets against themselves: {float(loss):.3e} ("
        + ", ".join(f"{k} {float(v):.2e}" for k, v in terms.items()) + ")")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
