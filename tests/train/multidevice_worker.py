"""Run in a subprocess with 2 fake CPU devices: jit on 1 device vs 2 devices vs pmap.

Prints one JSON line with the losses and the max parameter differences; with a workdir
argument it also trains 2 steps through the loop there (to resume on 1 device).
"""
from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, sys.argv[1])
from train_helpers import small_config  # noqa: E402

from uniinter_jax.run import Setup, create_state
from uniinter_jax.train import make_train_step  # noqa: E402
from uniinter_jax.run import data as data_lib
from uniinter_jax.train import loop, sharding  # noqa: E402


def main():
  assert jax.device_count() == 2, jax.devices()
  config = small_config()
  config.optim.eps = 1e-2  # Adam's first step is sign(g) for tiny g: keep it smooth to compare
  setup = Setup.from_config(config)
  loader, _ = data_lib.make_loader(config, batch_size=2)
  host = sharding.device_batch(next(loader))
  step = make_train_step(setup)
  state0 = jax.jit(lambda: create_state(setup, 0))()
  results = {}
  for n in (1, 2):
    mesh = sharding.make_mesh(jax.devices()[:n])
    rep, bsh = sharding.replicated(mesh), sharding.batch_sharding(mesh)
    state = jax.device_put(state0, rep)
    batch = {k: jax.device_put(v, bsh) for k, v in host.items()}
    f = jax.jit(step, in_shardings=(rep, bsh), out_shardings=(rep, rep))
    new, m = f(state, batch)
    results[n] = (jax.device_get(new.params), float(m["loss"]), float(m["grad_norm"]))
  # pmap over the 2 devices: each gets one sample.
  pm = jax.pmap(lambda s, b: step(s, b, axis_name="batch"), axis_name="batch")
  rep_state = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), state0)
  split = {k: v.reshape((2, 1) + v.shape[1:]) for k, v in host.items()}
  new_p, m_p = pm(rep_state, split)
  p_params = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), new_p.params)
  results["pmap"] = (p_params, float(m_p["loss"][0]), float(m_p["grad_norm"][0]))

  def maxdiff(a, b):
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))

  update = max(float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
               for x, y in zip(jax.tree_util.tree_leaves(results[1][0]),
                               jax.tree_util.tree_leaves(jax.device_get(state0.params))))
  out = {"loss": {str(k): v[1] for k, v in results.items()},
         "grad_norm": {str(k): v[2] for k, v in results.items()},
         "param_diff_1_2": maxdiff(results[1][0], results[2][0]),
         "param_diff_1_pmap": maxdiff(results[1][0], results["pmap"][0]),
         "update_size": update}
  if len(sys.argv) > 2:
    out["loop"] = loop.train(small_config(num_steps=4, stop_at=2), sys.argv[2], verbose=False)["step"]
  print(json.dumps(out))


if __name__ == "__main__":
  main()
