"""Batches of prepared samples from a mix of datasets, resumable and shardable.

Every process runs the same global index stream (`MixedIndexStream`) and
keeps its slice of each global batch: process p of P takes items
[p * B, (p + 1) * B) of each global batch of P * B draws, so processes never
overlap and together see exactly the single-process order. Augmentation
randomness of draw i comes from (seed, i) alone, so a batch is the same
whatever the worker count or the process layout. `state()` / `restore()` give
the iterator's position for checkpoints.
"""
from __future__ import annotations

import concurrent.futures
from typing import Sequence

import numpy as np

from uniinter_jax.data import pipeline
from uniinter_jax.data.mixing import MixedIndexStream, MixingConfig, Source
from uniinter_jax.text import TextFeatureCache


class Loader:
  """Iterates collated batches (dicts of numpy arrays + text features).

  Args:
    datasets: indexable datasets (`len`, `[i] -> Sample`), each with attributes
      `dataset` (name) and `task`.
    mixing: the mixing config.
    pipeline_config: host-side preparation settings.
    batch_size: per-process batch size.
    seed: the stream's seed.
    train: training augmentations on/off.
    text: a TextFeatureCache (features are added as "text_features" f32[B, D]).
    process_index, process_count: multi-host sharding.
    num_workers: threads preparing samples (0: in the calling thread).
  """

  def __init__(self, datasets: Sequence, mixing: MixingConfig, pipeline_config: pipeline.PipelineConfig,
               batch_size: int, seed: int, *, train: bool, text: TextFeatureCache,
               process_index: int = 0, process_count: int = 1, num_workers: int = 0):
    if batch_size < 1:
      raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    if not 0 <= process_index < process_count:
      raise ValueError(f"process_index: expected in [0, {process_count}), got {process_index}")
    self.datasets = list(datasets)
    sources = [Source(str(d.dataset), str(d.task), len(d)) for d in self.datasets]
    self.stream = MixedIndexStream(sources, mixing, seed)
    self.config = pipeline_config
    self.batch_size = int(batch_size)
    self.seed = int(seed)
    self.train = bool(train)
    self.text = text
    self.process_index, self.process_count = int(process_index), int(process_count)
    self._pool = concurrent.futures.ThreadPoolExecutor(num_workers) if num_workers > 0 else None

  def state(self) -> dict:
    return self.stream.state()

  def restore(self, state: dict) -> None:
    self.stream.restore(state)

  def _prepare(self, draw: int, src: int, item: int) -> dict:
    rng = np.random.default_rng([self.seed, 2, draw])
    sample = self.datasets[src][item]
    return pipeline.prepare(sample, self.config, rng, train=self.train)

  def __iter__(self):
    return self

  def __next__(self) -> dict:
    draws = [self.stream.next() for _ in range(self.batch_size * self.process_count)]
    mine = draws[self.process_index * self.batch_size:(self.process_index + 1) * self.batch_size]
    if self._pool is None:
      items = [self._prepare(*d) for d in mine]
    else:
      items = list(self._pool.map(lambda d: self._prepare(*d), mine))
    batch = pipeline.collate(items)
    batch["text_features"] = self.text.get(batch["text"])
    batch["draw"] = np.array([d[0] for d in mine], np.int64)
    return batch

  def close(self) -> None:
    if self._pool is not None:
      self._pool.shutdown(wait=True)
