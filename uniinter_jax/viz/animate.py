"""Animations of a motion and its interaction entities: GIF (Pillow) or MP4 (ffmpeg).

    animate(joints, Entities.from_sample(sample), "out.gif", views=("side", "top"))

One panel per view (`plots.VIEWS`: "side" is x-y, "top" the x-z floor plan), side
by side: the subject's skeleton (black), an optional ground-truth skeleton
(green, `ground_truth`), objects' points per frame (orange), other humans'
points and the partner's skeleton (blue), the static scene (grey, subsampled)
and the goal (red star). Axis limits are fixed over the whole clip.
"""
from __future__ import annotations

import dataclasses
import os
import shutil
from typing import Any, Sequence

import numpy as np

from uniinter_jax import skeleton as sk
from uniinter_jax.data.sample import Sample
from uniinter_jax.viz.plots import ENTITY_COLOURS, VIEWS, pyplot

SUBJECT_COLOUR = "black"
TRUTH_COLOUR = "tab:green"
PARTNER_COLOUR = ENTITY_COLOURS["humans"]


@dataclasses.dataclass(frozen=True)
class Entities:
  """What is drawn around the subject; world metres, frames aligned with its joints.

  humans / objects: tuples of f32[T, N, 3]; scenes: tuples of f32[N, 3] (static)
  or f32[T, N, 3]; partner_joints: f32[T, 22, 3] or None; goal: f32[3] or None.
  object_meshes: `scene_file.PosedMesh` per object (same order as `objects`) and
  scene_meshes: world-frame trimesh meshes, used by the GLB export where given
  (the animation draws the points).
  """
  humans: tuple[np.ndarray, ...] = ()
  objects: tuple[np.ndarray, ...] = ()
  scenes: tuple[np.ndarray, ...] = ()
  partner_joints: np.ndarray | None = None
  goal: np.ndarray | None = None
  object_meshes: tuple[Any, ...] = ()
  scene_meshes: tuple[Any, ...] = ()

  @classmethod
  def from_sample(cls, sample: Sample, loaded=None, *, swap: bool = False) -> "Entities":
    """A Sample's entities (and, from a `scene_file.LoadedScene`, its meshes).

    swap: the sample's second person is the subject (the pipeline's test-time
    rule for two-person data): the first person becomes the partner.
    """
    humans = tuple(np.asarray(e.points) for e in sample.humans)
    partner = sample.partner_joints
    if swap and sample.partner_joints is not None:
      partner = sample.joints
      if sample.subject_body is not None:
        humans = (np.asarray(sample.subject_body),) + humans[1:]
    return cls(humans=humans, objects=tuple(np.asarray(e.points) for e in sample.objects),
               scenes=tuple(np.asarray(e.points) for e in sample.scenes),
               partner_joints=None if partner is None else np.asarray(partner), goal=sample.goal,
               object_meshes=tuple(loaded.objects) if loaded is not None else (),
               scene_meshes=tuple(loaded.scene_meshes) if loaded is not None else ())

  def crop(self, start: int, num_frames: int) -> "Entities":
    """Frames [start, start + num_frames) of every per-frame array (meshes' poses too)."""
    sl = slice(int(start), int(start) + int(num_frames))
    dyn = lambda p: np.asarray(p)[sl] if np.ndim(p) == 3 else p  # noqa: E731
    meshes = tuple(dataclasses.replace(m, rotation=m.rotation[sl], translation=m.translation[sl])
                   for m in self.object_meshes)
    return dataclasses.replace(self, humans=tuple(dyn(p) for p in self.humans),
                               objects=tuple(dyn(p) for p in self.objects),
                               scenes=tuple(dyn(p) for p in self.scenes),
                               partner_joints=None if self.partner_joints is None else self.partner_joints[sl],
                               object_meshes=meshes)

  def check(self, num_frames: int) -> None:
    """Raises ValueError naming the field when a per-frame array does not have T frames."""
    for field in ("humans", "objects", "scenes"):
      for i, p in enumerate(getattr(self, field)):
        s = np.shape(p)
        static_ok = field == "scenes" and len(s) == 2
        if s[-1:] != (3,) or not (static_ok or (len(s) == 3 and s[0] == num_frames)):
          want = "(T, N, 3) or (N, 3)" if field == "scenes" else "(T, N, 3)"
          raise ValueError(f"entities.{field}[{i}]: expected shape {want} with T = {num_frames}, got {s}")
    if self.partner_joints is not None and np.shape(self.partner_joints) != (num_frames, sk.NUM_JOINTS, 3):
      raise ValueError(f"entities.partner_joints: expected shape ({num_frames}, 22, 3), "
                       f"got {np.shape(self.partner_joints)}")
    if self.goal is not None and np.shape(self.goal) != (3,):
      raise ValueError(f"entities.goal: expected shape (3,), got {np.shape(self.goal)}")


def _check_motion(name: str, joints, T: int | None = None) -> np.ndarray:
  j = np.asarray(joints, np.float32)
  if j.ndim != 3 or j.shape[1:] != (sk.NUM_JOINTS, 3) or (T is not None and j.shape[0] != T):
    want = f"({T if T is not None else 'T'}, 22, 3)"
    raise ValueError(f"{name}: expected shape {want}, got {j.shape}")
  if not np.all(np.isfinite(j)):
    raise ValueError(f"{name}: expected finite values, got NaN/inf")
  return j


def subsample_points(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
  """Keeps at most k points along axis -2 (the same indices in every frame)."""
  n = points.shape[-2]
  if n <= k:
    return points
  return points[..., np.sort(rng.choice(n, k, replace=False)), :]


def _limits(arrays: list[np.ndarray], a: int, b: int, pad: float = 0.2):
  lo = np.min([np.min(x.reshape(-1, 3)[:, [a, b]], 0) for x in arrays], 0) - pad
  hi = np.max([np.max(x.reshape(-1, 3)[:, [a, b]], 0) for x in arrays], 0) + pad
  return lo, hi


def checked_inputs(joints, entities, ground_truth):
  """(joints f32[T, 22, 3], ground truth or None, Entities checked against T) for the
  drawing and export functions; a Sample becomes its Entities."""
  j = _check_motion("joints", joints)
  T = j.shape[0]
  gt = None if ground_truth is None else _check_motion("ground_truth", ground_truth, T)
  if isinstance(entities, Sample):
    entities = Entities.from_sample(entities)
  ent = entities if entities is not None else Entities()
  ent.check(T)
  return j, gt, ent


def animate(joints: np.ndarray, entities: Entities | Sample | None = None, path: str = "motion.gif", *,
            views: Sequence[str] = ("side", "top"), fps: int = 30, title: str = "",
            ground_truth: np.ndarray | None = None, max_points: int = 400, dpi: int = 72,
            panel_size: float = 3.6, seed: int = 0, still_frames: int = 4) -> str:
  """Writes an animation of `joints` with its entities (or, to a .png, a still sheet of
  some of its frames); returns `path`.

  Args:
    joints: f32[T, 22, 3] the subject's motion, metres, y up.
    entities: an `Entities` (or a Sample, whose entities are used), frames
      aligned with `joints`; None draws the skeleton alone.
    path: ends in .gif (Pillow), .mp4 (needs ffmpeg on PATH) or .png (a still: `still_frames`
      frames evenly spaced from the first to the last, two to a row).
    views: panels, side by side, from `plots.VIEWS` ("side", "top").
    fps: frames per second of the file.
    title: a caption above the panels (e.g. the text prompt).
    ground_truth: optional f32[T, 22, 3] drawn in green under the subject.
    max_points: points per entity kept for drawing (scenes: 4x that).
    dpi, panel_size: resolution and panel size (inches).
    seed: which points the subsampling keeps.
    still_frames: frames of a .png sheet (>= 1, at most T).
  Returns:
    path. One frame per motion frame (T frames); a .png holds `still_frames` of them.
  Raises:
    ValueError naming the argument (shapes, views, extension); RuntimeError
    naming ffmpeg when an .mp4 is asked for without it.
  """
  j, gt, ent = checked_inputs(joints, entities, ground_truth)
  T = j.shape[0]
  views = tuple(views)
  if not views or any(v not in VIEWS for v in views):
    raise ValueError(f"views: expected a non-empty sequence of {tuple(VIEWS)}, got {views!r}")
  if int(fps) < 1:
    raise ValueError(f"fps: expected >= 1, got {fps}")
  ext = os.path.splitext(path)[1].lower()
  if ext not in (".gif", ".mp4", ".png"):
    raise ValueError(f"path: expected a file ending in .gif, .mp4 or .png, got {path!r}")
  if ext == ".png" and not 1 <= int(still_frames) <= T:
    raise ValueError(f"still_frames: expected 1 <= still_frames <= T = {T}, got {still_frames}")
  if ext == ".mp4" and shutil.which("ffmpeg") is None:
    raise RuntimeError(f"path: writing {path} (MP4) needs ffmpeg on PATH; install ffmpeg or write a .gif")
  try:
    from PIL import Image
  except ImportError as e:  # pragma: no cover - Pillow ships with matplotlib
    raise ImportError("uniinter_jax.viz.animate needs Pillow: pip install pillow") from e
  plt = pyplot()

  rng = np.random.default_rng(seed)
  humans = [subsample_points(np.asarray(p, np.float32), max_points, rng) for p in ent.humans]
  objects = [subsample_points(np.asarray(p, np.float32), max_points, rng) for p in ent.objects]
  scenes = [subsample_points(np.asarray(p, np.float32), 4 * max_points, rng) for p in ent.scenes]
  partner = None if ent.partner_joints is None else np.asarray(ent.partner_joints, np.float32)
  extent = [j] + ([gt] if gt is not None else []) + ([partner] if partner is not None else []) + humans + objects
  extent += [np.asarray(ent.goal, np.float32)[None]] if ent.goal is not None else []
  # Scenes (rooms) can be much larger than the action: the axes span everything else,
  # with a wider margin when there is a scene to show around it (clipped to the scene).
  scene_pts = [s.reshape(-1, 3) for s in scenes if s.size]
  pad = 0.75 if scene_pts else 0.2

  fig, axes = plt.subplots(1, len(views), figsize=(panel_size * len(views), panel_size + 0.5), dpi=dpi,
                           squeeze=False)
  axes = axes[0]
  updates = []
  for ax, view in zip(axes, views):
    a, b, xl, yl = VIEWS[view]
    lo, hi = _limits(extent, a, b, pad)
    if scene_pts:
      slo, shi = _limits(scene_pts, a, b, 0.05)
      lo, hi = np.maximum(lo, np.minimum(slo, lo + pad - 0.2)), np.minimum(hi, np.maximum(shi, hi - pad + 0.2))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(xl, fontsize=8)
    ax.set_ylabel(yl, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title(view, fontsize=8)
    for s in scenes:
      if s.ndim == 2:
        ax.scatter(s[:, a], s[:, b], s=1, c=ENTITY_COLOURS["scenes"], alpha=0.3, linewidths=0)
    dyn = [(s, ax.scatter(s[0, :, a], s[0, :, b], s=1, c=ENTITY_COLOURS["scenes"], alpha=0.3, linewidths=0,
                            animated=True)) for s in scenes if s.ndim == 3]
    dyn += [(p, ax.scatter(p[0, :, a], p[0, :, b], s=1, c=ENTITY_COLOURS["objects"], alpha=0.6, linewidths=0,
                           animated=True)) for p in objects]
    dyn += [(p, ax.scatter(p[0, :, a], p[0, :, b], s=1, c=PARTNER_COLOUR, alpha=0.25, linewidths=0,
                           animated=True)) for p in humans]
    if ent.goal is not None:
      ax.scatter([ent.goal[a]], [ent.goal[b]], marker="*", s=90, c="tab:red", zorder=5)
    skels = []
    for motion, colour, lw in ((gt, TRUTH_COLOUR, 2.2), (partner, PARTNER_COLOUR, 1.2), (j, SUBJECT_COLOUR, 1.6)):
      if motion is not None:
        lines = [ax.plot([], [], color=colour, lw=lw, solid_capstyle="round", animated=True)[0] for _ in sk.BONES]
        skels.append((motion, lines))
    updates.append((a, b, dyn, skels))
  caption = title if len(title) <= 90 else title[:87] + "..."
  fig.suptitle(caption or " ", fontsize=8)
  fig.tight_layout(rect=(0, 0.04, 1, 0.97))
  counter = fig.text(0.5, 0.01, "", ha="center", va="bottom", fontsize=7, animated=True)
  # Blitting: the axes, ticks and static points are drawn once; each frame restores
  # that background and draws only the moving artists (several times faster).
  canvas = fig.canvas
  canvas.draw()
  background = canvas.copy_from_bbox(fig.bbox)
  images = []
  try:
    for t in range(T):
      canvas.restore_region(background)
      for a, b, dyn, skels in updates:
        for pts, coll in dyn:
          coll.set_offsets(pts[t][:, [a, b]])
          coll.axes.draw_artist(coll)
        for motion, lines in skels:
          for (p, c), line in zip(sk.BONES, lines):
            line.set_data([motion[t, p, a], motion[t, c, a]], [motion[t, p, b], motion[t, c, b]])
            line.axes.draw_artist(line)
      counter.set_text(f"frame {t + 1}/{T}")
      fig.draw_artist(counter)
      images.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
  finally:
    plt.close(fig)
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  if ext == ".png":
    picks = np.unique(np.round(np.linspace(0, T - 1, int(still_frames))).astype(int))
    tiles = [images[i] for i in picks]
    cols = min(2, len(tiles))
    rows = [np.concatenate(tiles[r:r + cols] + [np.full_like(tiles[0], 255)] * (cols - len(tiles[r:r + cols])), axis=1)
            for r in range(0, len(tiles), cols)]
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)
  elif ext == ".gif":
    frames = [Image.fromarray(im) for im in images]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(round(1000.0 / fps)), loop=0,
                   optimize=False)
  else:
    _write_mp4(path, images, int(fps))
  return path


def _write_mp4(path: str, images: list[np.ndarray], fps: int) -> None:
  """Pipes RGB frames u8[H, W, 3] to ffmpeg (H.264, yuv420p)."""
  import subprocess
  h, w = images[0].shape[:2]
  cmd = [shutil.which("ffmpeg"), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s",
         f"{w}x{h}", "-r", str(fps), "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p",
         path]
  proc = subprocess.run(cmd, input=b"".join(im.tobytes() for im in images), capture_output=True)
  if proc.returncode != 0:
    raise RuntimeError(f"path: ffmpeg failed writing {path}: {proc.stderr.decode(errors='replace')[-500:]}")
