"""Task-balanced mixing of several datasets, as a resumable index stream.

`MixingConfig.paper()` draws tasks 1:1:1 (the paper: "a 1:1:1 mixing ratio by
task type"), items uniformly within a task's pool of datasets.
`MixingConfig.official()` reproduces the official code's per-dataset repeats
(manip x1, behave x1, ntu x3, chi3d x3, trumans x30 concatenated and
shuffled), i.e. dataset d is drawn with probability proportional to
repeats_d * len_d (about 2:1:2 by task on the real data, not 1:1:1).

Sampling is deterministic in (seed, draw index): the task/dataset choice of
draw i uses its own random stream, and within each pool items follow
per-epoch permutations, so the stream's whole state is the draw index and one
counter per pool (`state()` / `restore()`), a few integers to checkpoint.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

OFFICIAL_REPEATS = (("manip", 1.0), ("behave", 1.0), ("ntu", 3.0), ("chi3d", 3.0), ("trumans", 30.0))


@dataclasses.dataclass(frozen=True)
class MixingConfig:
  """mode: "task" (ratios per task) or "dataset" (repeats per dataset, the official scheme).

  weights: ((key, weight), ...) with task names or dataset names per the mode.
  A source whose key has no weight (or weight 0) is never drawn.
  """
  mode: str = "task"
  weights: tuple[tuple[str, float], ...] = (("hoi", 1.0), ("hhi", 1.0), ("hsi", 1.0))

  def __post_init__(self):
    if self.mode not in ("task", "dataset"):
      raise ValueError(f"mode: expected 'task' or 'dataset', got {self.mode!r}")
    for k, w in self.weights:
      if not (w >= 0 and np.isfinite(w)):
        raise ValueError(f"weights: expected finite weights >= 0, got {k}: {w}")

  @classmethod
  def paper(cls) -> "MixingConfig":
    return cls()

  @classmethod
  def official(cls) -> "MixingConfig":
    return cls("dataset", OFFICIAL_REPEATS)

  @classmethod
  def tasks(cls, **ratios: float) -> "MixingConfig":
    return cls("task", tuple(ratios.items()))


@dataclasses.dataclass(frozen=True)
class Source:
  """One dataset in the mix: its name, task and number of items."""
  dataset: str
  task: str
  size: int


class MixedIndexStream:
  """Draws (source index, item index) pairs according to a MixingConfig."""

  def __init__(self, sources: Sequence[Source], config: MixingConfig, seed: int):
    self.sources = list(sources)
    self.config = config
    self.seed = int(seed)
    weights = dict(config.weights)
    probs = np.zeros(len(self.sources))
    for i, s in enumerate(self.sources):
      if s.size <= 0:
        continue
      key = s.task if config.mode == "task" else s.dataset
      probs[i] = weights.get(key, 0.0)
    if config.mode == "task":
      # Within a task, items are uniform over its pool: split the task's weight by size.
      for task in {s.task for s in self.sources}:
        idx = [i for i, s in enumerate(self.sources) if s.task == task and s.size > 0]
        total = sum(self.sources[i].size for i in idx)
        for i in idx:
          probs[i] *= self.sources[i].size / total
    else:
      probs *= np.array([s.size for s in self.sources], float)
    known = {s.task if config.mode == "task" else s.dataset for s in self.sources if s.size > 0}
    wanted = {k for k, w in config.weights if w > 0}
    if config.mode == "task" and wanted - known:  # a missing dataset is fine, a missing task is not
      raise ValueError(f"weights: no data for {sorted(wanted - known)} (sources: "
                       f"{[(s.dataset, s.task, s.size) for s in self.sources]})")
    if probs.sum() <= 0:
      raise ValueError(f"weights: {config.weights} select none of the sources "
                       f"{[(s.dataset, s.task) for s in self.sources]}")
    self.probs = probs / probs.sum()
    self._cum = np.cumsum(self.probs)
    self.restore({"draw": 0, "counters": [0] * len(self.sources)})

  def state(self) -> dict:
    return {"draw": self._draw, "counters": list(self._counters)}

  def restore(self, state: dict) -> None:
    counters = list(state["counters"])
    if len(counters) != len(self.sources):
      raise ValueError(f"state: expected {len(self.sources)} counters, got {len(counters)}")
    self._draw = int(state["draw"])
    self._counters = [int(c) for c in counters]
    self._perm_cache: dict[tuple[int, int], np.ndarray] = {}

  def _perm(self, source: int, epoch: int) -> np.ndarray:
    key = (source, epoch)
    if key not in self._perm_cache:
      self._perm_cache = {k: v for k, v in self._perm_cache.items() if k[0] != source}
      rng = np.random.default_rng([self.seed, 1, source, epoch])
      self._perm_cache[key] = rng.permutation(self.sources[source].size)
    return self._perm_cache[key]

  def next(self) -> tuple[int, int, int]:
    """Returns (draw index, source index, item index) and advances."""
    u = np.random.default_rng([self.seed, 0, self._draw]).uniform()
    src = int(min(np.searchsorted(self._cum, u, side="right"), len(self.sources) - 1))
    c = self._counters[src]
    n = self.sources[src].size
    item = int(self._perm(src, c // n)[c % n])
    self._counters[src] += 1
    draw = self._draw
    self._draw += 1
    return draw, src, item
