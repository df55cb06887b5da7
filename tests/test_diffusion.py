"""Tests for uniinter_jax.diffusion: schedules, forward process, DDIM, guidance, dropout."""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized
from jax.test_util import check_grads

from uniinter_jax import diffusion as D

N = 1000


@pytest.fixture(scope="module")
def cosine():
  return D.make_schedule("cosine", N)


# ============================================================================ schedules
def test_cosine_schedule_matches_closed_form(cosine):
  abar = np.asarray(cosine.alphas_cumprod, np.float64)
  closed = D.cosine_alpha_bar(np.arange(1, N + 1) / N, 0.008)
  # Before the final, clipped step alpha_bar[i] = f((i + 1) / N) / f(0) exactly.
  np.testing.assert_allclose(abar[:-1], closed[:-1], rtol=2e-5, atol=1e-7)
  betas = np.asarray(cosine.betas, np.float64)
  assert betas.max() <= 0.999 + 1e-7
  np.testing.assert_allclose(betas[-1], 0.999, rtol=1e-6)  # f(1) = 0 -> beta = 1 -> clipped
  np.testing.assert_allclose(abar[-1], abar[-2] * (1 - 0.999), rtol=1e-4)
  np.testing.assert_allclose(abar[0], 1 - betas[0], rtol=1e-7)
  assert np.all(np.diff(abar) < 0)


def test_cosine_betas_recompute_official_formula():
  # beta_i = 1 - abar((i+1)/N) / abar(i/N) with abar(u) = cos^2((u + s)/(1 + s) * pi/2).
  n, s = 50, 0.008
  u = np.linspace(0, n, n + 1) / n
  ac = np.cos((u + s) / (1 + s) * np.pi * 0.5) ** 2
  ac = ac / ac[0]
  expected = np.clip(1 - ac[1:] / ac[:-1], 0, 0.999)
  np.testing.assert_allclose(D.cosine_betas(n), expected, rtol=1e-12)


def test_linear_schedule_official_scaling():
  sched = D.make_schedule("linear", 500)
  betas = np.asarray(sched.betas)
  np.testing.assert_allclose(betas[[0, -1]], [2e-4, 0.04], rtol=1e-6)
  np.testing.assert_allclose(np.asarray(sched.alphas_cumprod), np.cumprod(1 - betas.astype(np.float64)),
                             rtol=1e-5)


def test_make_schedule_rejects_bad_arguments():
  with pytest.raises(ValueError, match="kind"):
    D.make_schedule("sigmoid")
  with pytest.raises(ValueError, match="num_steps"):
    D.make_schedule("cosine", 1)


# ============================================================================ forward process
class QSampleTest(parameterized.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_q_sample_is_the_affine_map(self):
    sched = D.make_schedule("cosine", N)
    x0 = jax.random.normal(jax.random.key(0), (3, 4, 5))
    noise = jax.random.normal(jax.random.key(1), (3, 4, 5))
    t = jnp.array([1, 500, 999])
    out = self.variant(D.q_sample)(sched, x0, t, noise)
    abar = np.asarray(sched.alphas_cumprod)[[1, 500, 999]][:, None, None]
    np.testing.assert_allclose(out, np.sqrt(abar) * x0 + np.sqrt(1 - abar) * noise, rtol=1e-5, atol=1e-6)


def test_q_sample_moments_match_schedule(cosine):
  m = 200_000
  t_values = np.array([1, 100, 500, 900])
  x0 = jnp.array([0.7, -1.3, 2.0, 0.05])[:, None] * jnp.ones((4, m))
  t = jnp.asarray(t_values)
  _, noise, x_t = D.training_inputs(jax.random.key(3), cosine, x0)  # t ignored below
  x_t = D.q_sample(cosine, x0, t, noise)
  abar = np.asarray(cosine.alphas_cumprod)[t_values]
  mean, var = np.asarray(x_t.mean(axis=1)), np.asarray(x_t.var(axis=1))
  np.testing.assert_allclose(mean, np.sqrt(abar) * np.asarray(x0[:, 0]), atol=5 * np.sqrt(1 / m))
  np.testing.assert_allclose(var, 1 - abar, rtol=0.02, atol=1e-5)


def test_q_sample_gradients(cosine):
  noise = jax.random.normal(jax.random.key(1), (2, 3))
  t = jnp.array([10, 700])
  check_grads(lambda x0: D.q_sample(cosine, x0, t, noise), (jnp.ones((2, 3)),), order=2)


@pytest.mark.parametrize("noise_rng", ["jax", "hash"])
def test_q_sample_from_key_is_q_sample_of_its_generator(cosine, noise_rng):
  from uniinter_jax import noise as noise_lib
  key = jax.random.key(5)
  x0 = jax.random.normal(jax.random.key(6), (3, 4, 5))
  t = jnp.array([1, 300, 999])
  eps = (jax.random.normal(key, x0.shape) if noise_rng == "jax"
         else noise_lib.hash_normal(noise_lib.key_words(key), x0.shape))
  got = D.q_sample_from_key(cosine, x0, t, key, noise_rng)
  np.testing.assert_allclose(np.asarray(got), np.asarray(D.q_sample(cosine, x0, t, eps)), rtol=1e-6, atol=1e-6)
  # the two generators draw different streams of the same law
  other = D.q_sample_from_key(cosine, x0, t, key, "hash" if noise_rng == "jax" else "jax")
  assert not np.allclose(np.asarray(got[2]), np.asarray(other[2]), atol=1e-3)


def test_q_sample_from_key_rejects_an_unknown_generator(cosine):
  with pytest.raises(ValueError, match="noise_rng: expected 'jax' or 'hash', got 'rbg'"):
    D.q_sample_from_key(cosine, jnp.ones((2, 3)), jnp.array([1, 2]), jax.random.key(0), "rbg")


def test_q_sample_rejects_bad_shapes(cosine):
  with pytest.raises(ValueError, match="noise"):
    D.q_sample(cosine, jnp.ones((2, 3)), jnp.array([1, 2]), jnp.ones((2, 4)))
  with pytest.raises(ValueError, match="t must have shape"):
    D.q_sample(cosine, jnp.ones((2, 3)), jnp.array([1, 2, 3]), jnp.ones((2, 3)))


def test_sample_timesteps_range_is_1_to_n_minus_1():
  t = np.asarray(D.sample_timesteps(jax.random.key(0), 100_000, 10))
  assert t.dtype == np.int32
  assert set(np.unique(t)) == set(range(1, 10))


def test_draw_timesteps_is_the_official_uniform_draw():
  key = jax.random.key(4)
  np.testing.assert_array_equal(D.sample_timesteps(key, 64, 1000),
                                jax.random.randint(key, (64,), 1, 1000, dtype=jnp.int32))
  assert np.asarray(D.draw_timesteps(key, (), 1000)).shape == ()
  with pytest.raises(ValueError, match="num_steps"):
    D.draw_timesteps(key, (4,), 1)


def test_training_inputs_deterministic_in_key(cosine):
  x0 = jnp.ones((4, 6))
  a = D.training_inputs(jax.random.key(5), cosine, x0)
  b = D.training_inputs(jax.random.key(5), cosine, x0)
  c = D.training_inputs(jax.random.key(6), cosine, x0)
  for u, v in zip(a, b):
    np.testing.assert_array_equal(u, v)
  assert not np.array_equal(a[2], c[2])


def test_x0_objective_zero_for_oracle_and_positive_otherwise(cosine):
  x0 = jax.random.normal(jax.random.key(0), (4, 5))
  loss, aux = D.x0_objective(lambda x_t, t: x0, cosine, x0, jax.random.key(1))
  assert float(loss) == 0.0
  assert aux["x_t"].shape == x0.shape and aux["t"].shape == (4,)
  loss, _ = D.x0_objective(lambda x_t, t: x_t, cosine, x0, jax.random.key(1))
  assert float(loss) > 0.0


def test_predict_noise_inverts_q_sample(cosine):
  x0 = jax.random.normal(jax.random.key(0), (3, 7))
  noise = jax.random.normal(jax.random.key(1), (3, 7))
  t = jnp.array([1, 400, 990])
  eps = D.predict_noise(cosine, D.q_sample(cosine, x0, t, noise), t, x0)
  np.testing.assert_allclose(eps, noise, atol=2e-4)


# ============================================================================ target scale
def test_target_scale_round_trip_and_validation():
  h = jax.nn.softmax(jax.random.normal(jax.random.key(0), (2, 3, 4, 4, 4, 4)).reshape(2, 3, 4, -1), -1)
  x = D.heatmap_to_diffusion(h, 100.0)
  np.testing.assert_allclose(x.sum(-1), 100.0, rtol=1e-5)
  np.testing.assert_allclose(D.diffusion_to_heatmap(x, 100.0), h, rtol=1e-6)
  np.testing.assert_array_equal(D.heatmap_to_diffusion(h), h)  # official: scale 1
  with pytest.raises(ValueError, match="scale"):
    D.heatmap_to_diffusion(h, 0.0)


def test_voxel_coordinate_normalisation():
  grid = (48, 24, 16)
  v = jnp.array([[0.0, 0.0, 0.0], [47.0, 23.0, 15.0], [23.5, 11.5, 7.5]])
  n = D.normalize_voxel_coords(v, grid)
  np.testing.assert_allclose(n, [[-1, -1, -1], [1, 1, 1], [0, 0, 0]], atol=1e-6)
  np.testing.assert_allclose(D.denormalize_voxel_coords(n, grid), v, atol=1e-5)


# ============================================================================ DDIM
def test_ddim_timesteps_official_spacing():
  t, t_prev = D.ddim_timesteps(1000, 100)
  np.testing.assert_array_equal(t, np.arange(0, 1000, 10) + 1)
  np.testing.assert_array_equal(t_prev, np.concatenate([[0], np.arange(0, 990, 10) + 1]))
  assert t[-1] == 991 and t_prev[0] == 0
  t, t_prev = D.ddim_timesteps(1000, 300)  # 300 does not divide 1000: first 300 of range(0, N, 3)+1
  np.testing.assert_array_equal(t, np.arange(300) * 3 + 1)
  t, _ = D.ddim_timesteps(1000, 999)
  assert t.max() == 999
  for bad in (0, 1000):
    with pytest.raises(ValueError, match="num_steps"):
      D.ddim_timesteps(1000, bad)


def test_ddim_timesteps_quadratic_spacing():
  t, t_prev = D.ddim_timesteps(1000, 10, "quadratic")
  # 1 + round((i / 9)^2 * 998)
  np.testing.assert_array_equal(t, [1, 13, 50, 112, 198, 309, 445, 605, 790, 999])
  np.testing.assert_array_equal(t_prev, [0, 1, 13, 50, 112, 198, 309, 445, 605, 790])
  for n, s in ((1000, 2), (1000, 100), (1000, 500), (1000, 999), (50, 7), (10, 9)):
    t, t_prev = D.ddim_timesteps(n, s, "quadratic")
    assert len(t) == s and t[0] == 1 and t[-1] == n - 1 and t_prev[0] == 0
    assert np.all(np.diff(t) >= 1), (n, s, t)  # distinct, ascending
    np.testing.assert_array_equal(t_prev[1:], t[:-1])
    if s >= 3:  # denser at small t
      assert t[1] - t[0] <= t[-1] - t[-2]
  np.testing.assert_array_equal(D.ddim_timesteps(1000, 999, "quadratic")[0], np.arange(1, 1000))
  np.testing.assert_array_equal(D.ddim_timesteps(1000, 1, "quadratic")[0], [1])
  with pytest.raises(ValueError, match="spacing.*'cubic'"):
    D.ddim_timesteps(1000, 10, "cubic")


def test_ddim_sample_visits_the_quadratic_steps(cosine):
  """The eps oracle keeps x_t on the forward marginals at every visited t: the trajectory
  shows that ddim_sample(spacing="quadratic") visits ddim_timesteps(..., "quadratic")."""
  x0 = jax.random.normal(jax.random.key(0), (2, 5))
  x_T = jax.random.normal(jax.random.key(1), (2, 5))
  abar = cosine.alphas_cumprod
  ts = D.ddim_timesteps(1000, 10, "quadratic")[0][::-1]
  eps = (x_T - jnp.sqrt(abar[ts[0]]) * x0) / jnp.sqrt(1 - abar[ts[0]])

  def oracle(x_t, t, keep):
    return (x_t - jnp.sqrt(1 - abar[t])[:, None] * eps) / jnp.sqrt(abar[t])[:, None]

  out, traj = D.ddim_sample(oracle, cosine, (2, 5), jax.random.key(2), num_steps=10, x_T=x_T,
                            return_trajectory=True, spacing="quadratic")
  # at t = 999, abar = 2.4e-9: the oracle's x0 = (x_t - sqrt(1 - abar) eps) / sqrt(abar) turns
  # float32 rounding of x_t (eps32 |x_T|) into an error eps32 |x_T| / sqrt(abar_999) (about
  # 1e-3 here) that the later steps carry; 8x that is the bound
  tol = 8 * np.finfo(np.float32).eps * float(jnp.abs(x_T).max()) / float(jnp.sqrt(abar[999]))
  np.testing.assert_allclose(out, x0, atol=tol)
  expected = (np.sqrt(np.asarray(abar)[ts])[:, None, None] * np.asarray(x0)
              + np.sqrt(1 - np.asarray(abar)[ts])[:, None, None] * np.asarray(eps))
  np.testing.assert_allclose(traj, expected, atol=tol)
  # the uniform (official) steps start at 901, not 999: another trajectory from the same x_T
  _, traj_u = D.ddim_sample(oracle, cosine, (2, 5), jax.random.key(2), num_steps=10, x_T=x_T,
                            return_trajectory=True)
  assert np.abs(np.asarray(traj_u)[1:] - expected[1:]).max() > 10 * tol
  with pytest.raises(ValueError, match="spacing"):
    D.ddim_sample(oracle, cosine, (2, 5), jax.random.key(2), num_steps=10, spacing="linear")


@pytest.mark.parametrize("eta", [0.0, 0.5, 1.0])
def test_ddim_with_constant_oracle_returns_x0_exactly(cosine, eta):
  x0 = jax.random.normal(jax.random.key(0), (2, 3, 4))
  out = D.ddim_sample(lambda x_t, t, keep: x0, cosine, x0.shape, jax.random.key(1),
                      num_steps=20, eta=eta)
  np.testing.assert_array_equal(out, x0)


def test_ddim_eta0_with_noise_oracle_follows_forward_marginals(cosine):
  """An oracle that knows eps recovers x0 from every x_t; DDIM (eta=0) then keeps
  x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps at every visited t."""
  x0 = jax.random.normal(jax.random.key(0), (2, 5))
  x_T = jax.random.normal(jax.random.key(1), (2, 5))
  t_first = jnp.full((2,), 991)
  abar = cosine.alphas_cumprod
  eps = (x_T - jnp.sqrt(abar[t_first])[:, None] * x0) / jnp.sqrt(1 - abar[t_first])[:, None]

  def oracle(x_t, t, keep):
    return (x_t - jnp.sqrt(1 - abar[t])[:, None] * eps) / jnp.sqrt(abar[t])[:, None]

  out, traj = jax.jit(lambda k: D.ddim_sample(oracle, cosine, (2, 5), k, num_steps=100, x_T=x_T,
                                              return_trajectory=True))(jax.random.key(2))
  np.testing.assert_allclose(out, x0, atol=1e-4)
  ts = np.arange(0, 1000, 10)[::-1] + 1
  expected = (np.sqrt(np.asarray(abar)[ts])[:, None, None] * np.asarray(x0)
              + np.sqrt(1 - np.asarray(abar)[ts])[:, None, None] * np.asarray(eps))
  assert traj.shape == (100, 2, 5)
  np.testing.assert_allclose(traj, expected, atol=1e-4)


def test_ddim_same_key_same_sample_and_eta_uses_key(cosine):
  def fn(x_t, t, keep):
    return 0.5 * x_t * (t[:, None] / 1000.0)

  sample = jax.jit(lambda k, eta: D.ddim_sample(fn, cosine, (3, 4), k, num_steps=10, eta=eta))
  a, b = sample(jax.random.key(0), 0.0), sample(jax.random.key(0), 0.0)
  np.testing.assert_array_equal(a, b)
  assert not np.allclose(a, sample(jax.random.key(1), 0.0))
  x_T = jax.random.normal(jax.random.key(9), (3, 4))
  s1 = D.ddim_sample(fn, cosine, (3, 4), jax.random.key(0), num_steps=10, eta=1.0, x_T=x_T)
  s2 = D.ddim_sample(fn, cosine, (3, 4), jax.random.key(1), num_steps=10, eta=1.0, x_T=x_T)
  s0 = D.ddim_sample(fn, cosine, (3, 4), jax.random.key(1), num_steps=10, eta=0.0, x_T=x_T)
  assert not np.allclose(s1, s2)  # eta > 0: per-step noise from the key
  assert not np.allclose(s0, s2)
  s3 = D.ddim_sample(fn, cosine, (3, 4), jax.random.key(7), num_steps=10, eta=0.0, x_T=x_T)
  np.testing.assert_array_equal(s0, s3)  # eta = 0 and x_T given: the key is unused


def test_ddim_sample_equals_its_steps_one_by_one(cosine):
  """The scan is the DDIM loop: x_T and the per-step noise from the key's split, each step's
  x_t fed to the denoiser, the last x0 prediction returned."""
  def fn(x_t, t, keep):
    return jnp.tanh(x_t) * (1.0 - t[:, None] / 2000.0)

  key, shape = jax.random.key(3), (3, 4)
  ts, ts_prev = D.ddim_timesteps(cosine.num_steps, 5, "uniform")
  for eta in (0.0, 0.5, 1.0):
    out, traj = D.ddim_sample(fn, cosine, shape, key, num_steps=5, eta=eta, return_trajectory=True)
    k_init, k_steps = jax.random.split(key)
    step_keys = jax.random.split(k_steps, 5)
    x = jax.random.normal(k_init, shape, jnp.float32)
    for i, (t, t_prev) in enumerate(zip(ts[::-1], ts_prev[::-1])):
      np.testing.assert_allclose(traj[i], x, rtol=1e-6, atol=1e-6)
      tb, tpb = jnp.full((3,), t, jnp.int32), jnp.full((3,), t_prev, jnp.int32)
      x0 = fn(x, tb, jnp.ones((3,), bool))
      x = D.ddim_step(cosine, x, tb, tpb, x0, eta=eta, noise=jax.random.normal(step_keys[i], shape, jnp.float32))
    np.testing.assert_allclose(out, x0, rtol=1e-6, atol=1e-6)


def test_ddim_hash_noise_is_keyed_standard_normal_and_named(cosine):
  """noise_rng="hash": x_T and the eta noise from the key's counter-hash stream."""
  def fn(x_t, t, keep):
    return 0.5 * x_t * (t[:, None] / 1000.0)

  def sample(k, eta, rng="hash"):
    return D.ddim_sample(fn, cosine, (4, 5000), k, num_steps=5, eta=eta, noise_rng=rng, return_trajectory=True)

  (a, traj), (b, _) = sample(jax.random.key(0), 1.0), sample(jax.random.key(0), 1.0)
  np.testing.assert_array_equal(a, b)
  x_T = np.asarray(traj[0])
  # 20,000 N(0, 1) values: the mean's sd is 0.0071, the sd's 0.0050; each bound is 5 sigma
  assert abs(x_T.mean()) < 0.036 and abs(x_T.std() - 1.0) < 0.025
  assert abs(np.corrcoef(x_T[0], x_T[1])[0, 1]) < 0.071  # rows are not copies (5 sigma at n = 5,000)
  (c, traj_c) = sample(jax.random.key(1), 1.0)
  assert not np.allclose(traj_c[0], traj[0]) and not np.allclose(c, a)
  x_T_jax = sample(jax.random.key(0), 1.0, "jax")[1][0]
  assert not np.allclose(x_T_jax, x_T)  # a different stream from jax.random's
  # eta > 0 draws per-step noise from the key: the same x_T, other step noise
  e1 = D.ddim_sample(fn, cosine, (4, 50), jax.random.key(0), num_steps=5, eta=1.0, noise_rng="hash",
                     x_T=traj[0][:, :50])
  e0 = D.ddim_sample(fn, cosine, (4, 50), jax.random.key(0), num_steps=5, eta=0.0, noise_rng="hash",
                     x_T=traj[0][:, :50])
  assert not np.allclose(e1, e0)
  with pytest.raises(ValueError, match="noise_rng must be 'jax' or 'hash', got 'philox'"):
    D.ddim_sample(fn, cosine, (2, 3), jax.random.key(0), noise_rng="philox")


def test_ddim_step_general_eta_matches_formula(cosine):
  x_t = jax.random.normal(jax.random.key(0), (2, 3))
  x0 = jax.random.normal(jax.random.key(1), (2, 3))
  z = jax.random.normal(jax.random.key(2), (2, 3))
  t, tp = jnp.array([500, 500]), jnp.array([400, 400])
  a_t, a_p = (float(cosine.alphas_cumprod[500]), float(cosine.alphas_cumprod[400]))
  eps = (np.asarray(x_t) - np.sqrt(a_t) * np.asarray(x0)) / np.sqrt(1 - a_t)
  sigma = 0.3 * np.sqrt((1 - a_p) / (1 - a_t)) * np.sqrt(1 - a_t / a_p)
  want = np.sqrt(a_p) * x0 + np.sqrt(1 - a_p - sigma ** 2) * eps + sigma * np.asarray(z)
  got = D.ddim_step(cosine, x_t, t, tp, x0, eta=0.3, noise=z)
  np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
  with pytest.raises(ValueError, match="noise"):
    D.ddim_step(cosine, x_t, t, tp, x0, eta=0.3)


def test_ddim_sample_rejects_bad_arguments(cosine):
  fn = lambda x_t, t, keep: x_t
  with pytest.raises(ValueError, match="x_T"):
    D.ddim_sample(fn, cosine, (2, 3), jax.random.key(0), x_T=jnp.zeros((2, 4)))
  with pytest.raises(ValueError, match="eta"):
    D.ddim_sample(fn, cosine, (2, 3), jax.random.key(0), eta=-1.0)
  with pytest.raises(ValueError, match="num_steps"):
    D.ddim_sample(fn, cosine, (2, 3), jax.random.key(0), num_steps=1000)


# ============================================================================ guidance
def _two_branch_fn(x_t, t, keep):
  cond = 2.0 * x_t + 1.0
  uncond = -x_t
  return jnp.where(keep[:, None], cond, uncond)


def test_guided_x0_weights_0_and_1_and_none():
  x = jax.random.normal(jax.random.key(0), (3, 4))
  t = jnp.array([5, 6, 7])
  cond, uncond = 2.0 * x + 1.0, -x
  np.testing.assert_allclose(D.guided_x0(_two_branch_fn, x, t, None), cond)
  np.testing.assert_allclose(D.guided_x0(_two_branch_fn, x, t, 1.0), cond, rtol=1e-6, atol=1e-6)
  np.testing.assert_allclose(D.guided_x0(_two_branch_fn, x, t, 0.0), uncond, rtol=1e-6)
  np.testing.assert_allclose(D.guided_x0(_two_branch_fn, x, t, 3.0), uncond + 3.0 * (cond - uncond),
                             rtol=1e-6)


def test_ddim_guidance_weight_0_and_1_equal_single_branch_sampling(cosine):
  key = jax.random.key(4)
  run = lambda fn, w: D.ddim_sample(fn, cosine, (2, 4), key, num_steps=10, guidance_weight=w)
  cond_only = lambda x, t, keep: _two_branch_fn(x, t, jnp.ones_like(keep))
  uncond_only = lambda x, t, keep: _two_branch_fn(x, t, jnp.zeros_like(keep))
  np.testing.assert_allclose(run(_two_branch_fn, 1.0), run(cond_only, None), rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(run(_two_branch_fn, 0.0), run(uncond_only, None), rtol=1e-5, atol=1e-5)


def test_drop_conditions_per_sample_and_independent():
  b = 4000
  uiv = jnp.ones((b, 2, 2, 2, 2, 3))
  text = jnp.ones((b, 5))
  u, tx = D.drop_conditions(jax.random.key(0), uiv, text, 0.3, 0.6)
  u_kept = np.asarray(u.reshape(b, -1))
  t_kept = np.asarray(tx)
  # Whole samples are either kept or zeroed.
  assert set(np.unique(u_kept.min(1) == u_kept.max(1))) == {True}
  assert set(np.unique(t_kept.min(1) == t_kept.max(1))) == {True}
  ku, kt = u_kept[:, 0] > 0, t_kept[:, 0] > 0
  assert abs(1 - ku.mean() - 0.3) < 0.03 and abs(1 - kt.mean() - 0.6) < 0.03
  assert abs((~ku & ~kt).mean() - 0.18) < 0.03  # independent drops
  u0, t0 = D.drop_conditions(jax.random.key(0), uiv, text, 0.0, 1.0)
  np.testing.assert_array_equal(u0, uiv)
  np.testing.assert_array_equal(t0, 0 * text)
  u1, _ = D.drop_conditions(jax.random.key(0), uiv, text, 0.3, 0.6)
  np.testing.assert_array_equal(u1, u)  # same key, same drops
  with pytest.raises(ValueError, match="p_uiv"):
    D.drop_conditions(jax.random.key(0), uiv, text, 1.5, 0.1)
  with pytest.raises(ValueError, match="text"):
    D.mask_conditions(uiv, text[:3], jnp.ones(b, bool), jnp.ones(b, bool))
