"""Static plots of a `Sample`: skeleton stick figures at a few frames plus the
UIV entities, from above (x-z floor plan) and from the side (x-y).

matplotlib is imported lazily, so the library imports without it; a missing
matplotlib raises ImportError naming the extra to install.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from uniinter_jax import skeleton as sk
from uniinter_jax.data.sample import Sample

ENTITY_COLOURS = {"humans": "tab:blue", "objects": "tab:orange", "scenes": "0.55"}
VIEWS = {"top": (0, 2, "x (m)", "z (m)"), "side": (0, 1, "x (m)", "y (m, up)")}


def pyplot():
  try:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
  except ImportError as e:  # pragma: no cover - exercised only without matplotlib
    raise ImportError("uniinter_jax.viz needs matplotlib: pip install -e '.[viz]'") from e
  return plt


def draw_skeleton(ax, joints: np.ndarray, view: str = "side", **kw) -> None:
  """Draws one pose joints f[22, 3] (metres) as bones on a matplotlib axis."""
  a, b, _, _ = VIEWS[view]
  for p, c in sk.BONES:
    ax.plot([joints[p, a], joints[c, a]], [joints[p, b], joints[c, b]], **kw)


def plot_sample(ax, sample: Sample, view: str = "side", frames: Sequence[int] | None = None,
                max_points: int = 1500, seed: int = 0) -> None:
  """Draws a sample's subject at `frames` (default 4 evenly spaced) and its entities.

  Entity points are drawn at the same frames (per-frame entities) or once
  (static scenes), subsampled to `max_points` per entity for legibility.
  """
  if view not in VIEWS:
    raise ValueError(f"view: expected one of {tuple(VIEWS)}, got {view!r}")
  T = sample.num_frames
  frames = list(np.linspace(0, T - 1, 4).round().astype(int)) if frames is None else list(frames)
  a, b, xl, yl = VIEWS[view]
  rng = np.random.default_rng(seed)
  for field, colour in ENTITY_COLOURS.items():
    for e in getattr(sample, field):
      pts = np.asarray(e.points)
      chunks = [pts] if pts.ndim == 2 else [pts[f] for f in frames]
      for chunk in chunks:
        if chunk.shape[0] > max_points:
          chunk = chunk[rng.choice(chunk.shape[0], max_points, replace=False)]
        ax.scatter(chunk[:, a], chunk[:, b], s=1, c=colour, alpha=0.35, linewidths=0)
  if sample.partner_joints is not None:
    for f in frames:
      draw_skeleton(ax, sample.partner_joints[f], view, color="tab:blue", lw=1.0)
  cmap = pyplot().get_cmap("viridis")
  for i, f in enumerate(frames):
    draw_skeleton(ax, sample.joints[f], view, color=cmap(i / max(len(frames) - 1, 1)), lw=1.6)
  if sample.goal is not None:
    ax.scatter([sample.goal[a]], [sample.goal[b]], marker="*", s=120, c="tab:red", zorder=5)
  ax.set_xlabel(xl)
  ax.set_ylabel(yl)
  ax.set_aspect("equal", adjustable="datalim")


def render_samples(samples: Sequence[Sample], titles: Sequence[str] | None = None):
  """A figure with one column per sample: a top view above a side view. Returns the figure."""
  plt = pyplot()
  fig, axes = plt.subplots(2, len(samples), figsize=(4.2 * len(samples), 8.0), squeeze=False)
  for j, s in enumerate(samples):
    plot_sample(axes[0, j], s, "top")
    plot_sample(axes[1, j], s, "side")
    axes[0, j].set_title(titles[j] if titles else f"{s.task}: {s.text}", fontsize=9, wrap=True)
  fig.tight_layout()
  return fig
