"""What a perfect generator would score on HSI: samples of the synthetic benchmark's own
conditional distribution, by approximate Bayesian computation (numpy).

A test window's condition (the scene and the goal in the frame of the window's first frame,
and the caption) does not fix its motion: the walker's speed and bone scale, and how far the
walk has gone when the window starts, are hidden. A generator that samples the data's own
p(motion | condition) therefore errs on one-sample measures such as TRUMANS' MPJPE, and the
mean of that distribution, the best single guess, errs less. This module estimates both
from the generator itself:

- a *pool* of HSI walks drawn from the generator (`hsi_episode`, a stream of its own,
  disjoint from every split), every window of every walk a candidate;
- per test window, the pool windows whose conditions lie within a radius of its own
  (`hsi_window_condition`; ABC rejection), each moved rigidly into the test window's frame
  (`move_window`): draws of the data's conditional distribution given a condition within
  that radius;
- their mean: the data's conditional mean.

The condition is matched on what the generator makes depend on the hidden draws: the goal
in the window's frame (how far the walk still has to go), the forward positions of the
furniture (which the generator places relative to where the walk began), and, exactly, the
number of boxes and whether the path bends (the caption). What else the condition holds tells
little or nothing more of the hidden draws: the generator draws the boxes' sizes and names
independently of them and offsets the boxes sideways by a draw of its own, so matching those
too would mostly thin the matches.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from uniinter_jax.data import synthetic

# the pool's own random stream, apart from the splits (synthetic.SPLITS) of every seed
POOL_STREAM = 97


def _frame(ep: synthetic.HsiEpisode, frame: int):
  frame = int(frame)
  if not 0 <= frame < len(ep.yaw):
    raise ValueError(f"frame: expected 0 <= frame < {len(ep.yaw)}, got {frame}")
  return ep.root_xz[frame], float(np.cos(ep.yaw[frame])), float(np.sin(ep.yaw[frame]))


def to_window_frame(points_xz: np.ndarray, ep: synthetic.HsiEpisode, frame: int) -> np.ndarray:
  """Floor points f[..., 2] (x, z) -> the frame of `ep` at `frame`: (left, forward) metres
  from the pelvis, forward along its heading."""
  o, c, s = _frame(ep, frame)
  d = np.asarray(points_xz, np.float64) - o
  return np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], axis=-1)


def hsi_window_condition(ep: synthetic.HsiEpisode, frame: int) -> tuple[tuple[int, int], np.ndarray]:
  """(key, features) of the window of `ep` that starts at `frame`.

  key: (number of boxes, whether the path bends), matched exactly. features: f64[4] in
  metres, the goal's (left, forward) position and the nearest and farthest forward
  positions of the boxes' centres, all in the window's first frame (`to_window_frame`).
  """
  goal = to_window_frame(ep.goal, ep, frame)
  fwd = np.sort(to_window_frame(np.array([[b.cx, b.cz] for b in ep.boxes]), ep, frame)[:, 1])
  return (len(ep.boxes), int(ep.detour)), np.array([goal[0], goal[1], fwd[0], fwd[-1]])


def move_window(src: synthetic.HsiEpisode, src_frame: int, dst: synthetic.HsiEpisode, dst_frame: int,
                num_frames: int) -> np.ndarray:
  """Joints f64[num_frames, 22, 3] of `src` from `src_frame` on, moved rigidly (a turn about
  the vertical and a floor shift) so that its first frame's pelvis floor point and heading
  are those of `dst` at `dst_frame`: the window as the condition of dst's window frames it."""
  T = int(num_frames)
  if not 0 <= int(src_frame) <= len(src.joints) - T:
    raise ValueError(f"src_frame: expected 0 <= src_frame <= {len(src.joints) - T} for {T} frames, got {src_frame}")
  j = np.asarray(src.joints[int(src_frame):int(src_frame) + T], np.float64)
  local = to_window_frame(j[..., [0, 2]], src, src_frame)
  o, c, s = _frame(dst, dst_frame)
  out = j.copy()
  out[..., 0] = c * local[..., 0] + s * local[..., 1] + o[0]
  out[..., 2] = -s * local[..., 0] + c * local[..., 1] + o[1]
  return out


@dataclasses.dataclass(frozen=True)
class HsiPool:
  """Every window of `num_frames` of some HSI walks, indexed by condition (`hsi_pool`)."""
  episodes: tuple
  num_frames: int
  keys: np.ndarray      # int[W, 2]
  features: np.ndarray  # f64[W, 4]
  refs: np.ndarray      # int[W, 2]: (episode, start frame)

  @classmethod
  def build(cls, episodes, num_frames: int) -> "HsiPool":
    T = int(num_frames)
    if not episodes:
      raise ValueError("episodes: expected at least one HSI walk")
    keys, feats, refs = [], [], []
    for e, ep in enumerate(episodes):
      if len(ep.joints) < T:
        raise ValueError(f"episodes: walk {e} has {len(ep.joints)} frames, fewer than num_frames = {T}")
      for a in range(len(ep.joints) - T + 1):
        k, f = hsi_window_condition(ep, a)
        keys.append(k)
        feats.append(f)
        refs.append((e, a))
    return cls(tuple(episodes), T, np.asarray(keys, np.int64), np.asarray(feats), np.asarray(refs, np.int64))

  def matches(self, ep: synthetic.HsiEpisode, frame: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The pool windows whose conditions lie within `radius` (metres) of the condition of
    `ep`'s window at `frame` (the same key; Euclidean distance of the features): (refs
    int[M, 2], distances f64[M]), nearest first. ABC rejection: they are draws of the data's
    motion given a condition within `radius` of that window's."""
    if not float(radius) > 0:
      raise ValueError(f"radius: expected > 0 metres, got {radius}")
    key, f = hsi_window_condition(ep, frame)
    same = np.flatnonzero(np.all(self.keys == np.asarray(key), axis=1))
    d = np.linalg.norm(self.features[same] - f, axis=1)
    order = np.argsort(d, kind="stable")
    order = order[d[order] <= float(radius)]
    return self.refs[same[order]], d[order]

  def posterior(self, ep: synthetic.HsiEpisode, frame: int, radius: float, k: int,
                rng: np.random.Generator) -> dict:
    """The data's motion given the condition of `ep`'s window at `frame`, in `ep`'s world frame:

      draws   f64[k, num_frames, 22, 3], k of the `matches` within `radius`, drawn without
              replacement;
      mean    f64[num_frames, 22, 3], the mean of every match (the conditional mean);
      matches, walks  how many windows matched, from how many walks.
    """
    if int(k) < 1:
      raise ValueError(f"k: expected >= 1, got {k}")
    refs, _ = self.matches(ep, frame, radius)
    if len(refs) < int(k):
      key, _ = hsi_window_condition(ep, frame)
      raise ValueError(f"radius: {len(refs)} pool windows (of {len(self.refs)}, {len(self.episodes)} walks) lie "
                       f"within {radius} m of the condition of frame {frame} ({key[0]} box(es), "
                       f"detour={bool(key[1])}), fewer than k = {k}; widen the radius or pool more walks")
    moved = np.stack([move_window(self.episodes[e], a, ep, frame, self.num_frames) for e, a in refs])
    pick = rng.choice(len(refs), size=int(k), replace=False)
    return {"draws": moved[pick], "mean": moved.mean(axis=0), "matches": int(len(refs)),
            "walks": int(len(np.unique(refs[:, 0])))}


def hsi_pool(config: synthetic.SyntheticConfig, num_walks: int, num_frames: int, seed: int = 0) -> HsiPool:
  """A pool of `num_walks` walks of the HSI generator under `config`, from a stream apart from
  every split (`POOL_STREAM`, then `seed`): the data's distribution, none of its samples."""
  if int(num_walks) < 1:
    raise ValueError(f"num_walks: expected >= 1, got {num_walks}")
  head = [int(config.seed), POOL_STREAM, int(seed)]
  eps = [synthetic.hsi_episode(np.random.default_rng(np.random.SeedSequence(head + [i])), config)
         for i in range(int(num_walks))]
  return HsiPool.build(eps, num_frames)
