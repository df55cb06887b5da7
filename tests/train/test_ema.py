"""The EMA of the parameters: constant decay (the default) and the power EMA (`optim.ema="power"`)."""
from __future__ import annotations

import jax
import numpy as np
import pytest

from train_helpers import small_config
from uniinter_jax.train import loop
from uniinter_jax.run.setup import Setup, ema_decay_at


def _ema_weights(n: int, gamma: float) -> np.ndarray:
  """The weight of update k = 1..n in the EMA after n updates, by running the recursion on
  unit vectors (parameters k = e_k; the initialisation e_0 is column 0)."""
  w = np.zeros(n + 1)
  w[0] = 1.0
  for step in range(n):
    d = float(ema_decay_at(step, 0.0, gamma))
    w *= d
    w[step + 1] += 1.0 - d
  return w


@pytest.mark.parametrize("gamma", [6.94, 16.97])
def test_power_ema_weights_are_the_closed_form(gamma):
  n = 400
  w = _ema_weights(n, gamma)
  k = np.arange(1, n + 1, dtype=np.float64)
  closed = (k ** (gamma + 1) - (k - 1) ** (gamma + 1)) / n ** (gamma + 1)
  assert w[0] == 0.0  # the first update's decay is 0: nothing of the initialisation is left
  np.testing.assert_allclose(w[1:], closed, rtol=1e-4, atol=1e-9)  # float32 decays over 400 products
  assert abs(w.sum() - 1.0) < 1e-4
  # EDM2's relative width: the sd of k / n under the weights
  mean = (w[1:] * k / n).sum()
  sd = np.sqrt((w[1:] * (k / n - mean) ** 2).sum())
  sigma_rel = np.sqrt((gamma + 1) / ((gamma + 2) ** 2 * (gamma + 3)))
  assert abs(sd - sigma_rel) < 0.005, (sd, sigma_rel)  # the discrete sum is within 1/n of the integral
  assert abs(sigma_rel - {6.94: 0.10, 16.97: 0.05}[gamma]) < 1e-3


def test_power_ema_length_grows_with_the_run():
  # the same gamma averages the end of any run: half of the weight on the last 8.4 % of the
  # updates (continuous limit: 1 - a^(gamma + 1) = 1/2 at a = 0.5^(1 / 7.94) = 0.916)
  for n in (100, 4800):
    w = _ema_weights(n, 6.94)[1:]
    tail = w[int(round(0.916 * n)):].sum()
    assert 0.45 < tail < 0.55, (n, tail)


def test_constant_ema_decay_is_the_decay():
  assert float(ema_decay_at(0, 0.99, None)) == pytest.approx(0.99)
  assert float(ema_decay_at(5000, 0.99, None)) == pytest.approx(0.99)


def test_ema_config_is_checked():
  c = small_config()
  assert c.optim.ema == "power" and Setup.from_config(c).ema_gamma == pytest.approx(6.94)  # the recipe's
  c.optim.ema = "constant"
  assert Setup.from_config(c).ema_gamma is None
  c.optim.ema = "power"
  c.optim.ema_gamma = 0.0
  with pytest.raises(ValueError, match=r"config.optim.ema_gamma: expected a finite number > 0, got 0.0"):
    Setup.from_config(c)
  c.optim.ema = "polyak"
  with pytest.raises(ValueError, match=r"config.optim.ema: expected one of \('constant', 'power'\), got 'polyak'"):
    Setup.from_config(c)
  c.optim.ema = "constant"
  c.optim.ema_decay = 1.0
  with pytest.raises(ValueError, match=r"config.optim.ema_decay: expected a decay in \[0, 1\), got 1.0"):
    Setup.from_config(c)


def test_power_ema_reaches_the_train_step(tmp_path):
  from uniinter_jax.generate import Generator
  c = small_config(num_steps=2, checkpoint_every=1)
  c.data.text_encoder = "hash"
  c.optim.ema = "power"
  wd = str(tmp_path / "run")
  loop.train(c, wd, verbose=False)

  def load(step, ema):
    return Generator.from_workdir(wd, step=step, ema=ema).variables

  p1, p2 = load(1, False), load(2, False)
  e1, e2 = load(1, True), load(2, True)
  flat = lambda tree: np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in jax.tree_util.tree_leaves(tree)])
  p1, p2, e1, e2 = map(flat, (p1, p2, e1, e2))
  assert np.abs(p2 - p1).max() > 1e-4  # the second update moved the parameters
  np.testing.assert_array_equal(e1, p1)  # beta_1 = 0: the EMA after one update is that update
  beta2 = 0.5 ** (6.94 + 1)
  np.testing.assert_allclose(e2, beta2 * p1 + (1 - beta2) * p2, rtol=0, atol=1e-6)
  # not a copy of p2 nor a constant decay: the EMA stands beta2 of the way back to p1
  ratio = np.abs(e2 - p2).max() / (beta2 * np.abs(p1 - p2).max())
  assert 0.5 < ratio < 1.5, ratio
