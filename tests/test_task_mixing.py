"""The training mix of a config: `data.mixing` and `data.task_weights` (`run.data.task_mixing`)."""
from __future__ import annotations

import collections

import numpy as np
import pytest

from experiments.configs import base
from uniinter_jax.data.mixing import MixingConfig
from uniinter_jax.run import data as data_lib


def _config(mixing="task", weights=""):
  c = base.get_config("unified", "tiny")
  c.data.mixing, c.data.task_weights = mixing, weights
  return c


def test_empty_weights_are_one_to_one_to_one_and_named_tasks_are_scaled():
  tasks = ["hhi", "hoi", "hsi"]
  assert data_lib.task_mixing(_config(), tasks) == MixingConfig("task", (("hhi", 1.0), ("hoi", 1.0), ("hsi", 1.0)))
  got = dict(data_lib.task_mixing(_config(weights=" hhi=2, hsi = 0.5 "), tasks).weights)
  assert got == {"hhi": 2.0, "hoi": 1.0, "hsi": 0.5}
  assert data_lib.task_mixing(_config("official"), tasks) == MixingConfig.official()


def test_the_loader_draws_tasks_in_the_weighted_ratio():
  c = _config(weights="hhi=2")
  c.data.synthetic_sequences = 4
  loader, desc = data_lib.make_loader(c, batch_size=2)
  assert desc.endswith("; tasks drawn hhi 2 : hoi 1 : hsi 1"), desc
  n = 6000
  draws = collections.Counter(loader.stream.sources[s].task for _, s, _ in (loader.stream.next() for _ in range(n)))
  # 1:2:1 -> 1/4, 1/2, 1/4; the binomial's std at n = 6000 is <= 0.0065, the bound 4.6 of them
  np.testing.assert_allclose([draws["hoi"] / n, draws["hhi"] / n, draws["hsi"] / n], [0.25, 0.5, 0.25], atol=0.03)


@pytest.mark.parametrize("mixing, weights, match", [
    ("task", "hhi", r"data.task_weights: expected comma-separated task=weight items .*\['hhi', 'hoi', 'hsi'\], "
                    r"got 'hhi'"),
    ("task", "compound=2", r"data.task_weights: .*got 'compound=2'"),
    ("task", "hhi=0", r"data.task_weights: expected a finite weight > 0 for 'hhi', got '0'"),
    ("task", "hhi=-1", r"data.task_weights: expected a finite weight > 0 for 'hhi', got '-1'"),
    ("task", "hhi=inf", r"data.task_weights: expected a finite weight > 0 for 'hhi', got 'inf'"),
    ("task", "hhi=two", r"data.task_weights: expected a finite weight > 0 for 'hhi', got 'two'"),
    ("official", "hhi=2", r"data.task_weights: weighs tasks, which data.mixing='official' does not draw by"),
    ("offical", "", r"data.mixing: expected one of \('official', 'task'\), got 'offical'"),
])
def test_bad_mixing_is_an_error_naming_the_field(mixing, weights, match):
  with pytest.raises(ValueError, match=match):
    data_lib.task_mixing(_config(mixing, weights), ["hhi", "hoi", "hsi"])
