"""`generative.sliding_sources`: the foot sliding and jitter of the data, of the teacher-forced
x0 and of the sampler, measured the same way, on a stand-in sampler whose output is known."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import save_untrained_run, tiny_run_config

import jax

from uniinter_jax.eval import generative, metrics, report
from uniinter_jax.generate import Generator


@pytest.fixture(scope="module")
def gen_and_windows(tmp_path_factory):
  wd = str(tmp_path_factory.mktemp("run"))
  save_untrained_run(wd, tiny_run_config("hoi", 8), step=1)
  gen = Generator.from_workdir(wd)
  return gen, report.windows(gen, report.task_samples(gen.config, "hoi", "test", 1), "sliding")


def test_sources_are_scored_alike_and_jitter_shows_in_the_acceleration(gen_and_windows, monkeypatch):
  gen, batch = gen_and_windows
  truth = np.asarray(batch["joints"], np.float64)
  noise = 0.02 * np.random.default_rng(0).normal(size=truth.shape)  # a new 2 cm error in every frame

  def stand_in(self, batch, key, *, num_samples=1, num_steps=10, eta=0.0, **kw):
    """Returns the ground truth (eta 0) or the ground truth with per-frame noise (eta 1)."""
    out = truth + (noise if eta > 0 else 0.0)
    return np.repeat(out[:, None], num_samples, axis=1).astype(np.float32)

  monkeypatch.setattr(Generator, "sample", stand_in)
  got = generative.sliding_sources(gen, batch, ts=(1, 20), samplers=((4, 0.0), (4, 1.0)), key=jax.random.key(0),
                                   num_samples=2)
  world = gen.to_world(truth, batch)
  data_fs = float(np.mean([metrics.foot_sliding(w) for w in world]))
  assert got["data"] == {"foot_sliding": pytest.approx(data_fs), "accel_ratio": 1.0}
  exact, noisy = got["samplers"]
  assert (exact["num_steps"], exact["eta"], noisy["eta"]) == (4, 0.0, 1.0)
  assert exact["foot_sliding"] == pytest.approx(data_fs, rel=1e-5)  # the data itself, through the same path
  assert exact["accel_ratio"] == pytest.approx(1.0, rel=1e-5)
  assert noisy["accel_ratio"] > 2.0  # 2 cm per frame against the data's sub-centimetre accelerations
  assert noisy["foot_sliding"] > exact["foot_sliding"]
  assert sorted(got["teacher_forced"]) == [1, 20]
  for v in got["teacher_forced"].values():
    assert np.isfinite(v["foot_sliding"]) and np.isfinite(v["accel_ratio"])  # an untrained model: values only
