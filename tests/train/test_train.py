"""Training: entry point, resume, multi-device / pmap agreement, 2-process run, learning."""
from __future__ import annotations

import glob
import json
import os
import socket

import jax
import numpy as np
import pytest

from train_helpers import CACHE_ENV, REPO, SMALL_FLAGS, run_python, small_config
from uniinter_jax.train import logging as log_lib
from uniinter_jax.train import loop

HERE = os.path.dirname(os.path.abspath(__file__))


def _params(workdir_state):
  return jax.tree_util.tree_leaves(jax.device_get(workdir_state.params))


def test_entry_point_tiny_run_writes_checkpoints_and_logs(tmp_path):
  wd = str(tmp_path / "run")
  out = run_python(["-m", "experiments.train", "--config=experiments/configs/hoi.py:tiny", f"--workdir={wd}",
                    "--config.train.num_steps=3", "--config.train.checkpoint_every=2", *SMALL_FLAGS])
  assert out.returncode == 0, out.stderr[-3000:]
  assert "synthetic benchmark" in out.stdout
  steps = sorted(int(d) for d in os.listdir(os.path.join(wd, "checkpoints")) if d.isdigit())
  assert steps == [2, 3]
  assert json.load(open(os.path.join(wd, "config.json")))["train"]["num_steps"] == 3
  lines = [json.loads(l) for l in open(os.path.join(wd, "metrics.jsonl"))]
  assert [l["step"] for l in lines] == [1, 2, 3]
  (event_file,) = glob.glob(os.path.join(wd, "tensorboard", "events.out.tfevents.*"))
  events = log_lib.read_events(event_file)
  assert [s for s, v in events if "loss" in v] == [1, 2, 3]
  assert {"loss", "lr", "grad_norm", "steps_per_s", "loss_rec", "loss_ori"} <= set(events[-1][1])


def test_resume_is_exact_and_other_config_is_refused(tmp_path):
  straight = loop.train(small_config(num_steps=4), str(tmp_path / "a"), verbose=False)
  first = loop.train(small_config(num_steps=4, stop_at=2), str(tmp_path / "b"), verbose=False)
  assert first["step"] == 2
  second = loop.train(small_config(num_steps=4), str(tmp_path / "b"), verbose=False)
  assert second["step"] == 4
  assert log_lib.read_resumes(str(tmp_path / "a")) == []
  (resume,) = log_lib.read_resumes(str(tmp_path / "b"))  # the trainer's record of the resume
  assert (resume["step"], resume["to_step"], resume["process_count"], resume["device_count"]) == (2, 4, 1, 1)
  assert resume["time"].endswith("Z")
  for x, y in zip(_params(straight["state"]), _params(second["state"])):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
  np.testing.assert_array_equal(jax.device_get(straight["state"].rng), jax.device_get(second["state"].rng))
  other = small_config(num_steps=6)
  other.model.widths = (16,)
  other.model.cond_widths = (16, 16)
  with pytest.raises(ValueError, match="different config.*widths"):
    loop.train(other, str(tmp_path / "b"), verbose=False)


def test_one_vs_two_devices_and_pmap_agree_and_resume_on_one_device(tmp_path):
  wd = str(tmp_path / "md")
  out = run_python([os.path.join(HERE, "multidevice_worker.py"), HERE, wd],
                   env={"XLA_FLAGS": "--xla_force_host_platform_device_count=2"})
  assert out.returncode == 0, out.stderr[-3000:]
  r = json.loads(out.stdout.strip().splitlines()[-1])
  np.testing.assert_allclose(r["loss"]["2"], r["loss"]["1"], rtol=1e-5)
  np.testing.assert_allclose(r["loss"]["pmap"], r["loss"]["1"], rtol=1e-5)
  np.testing.assert_allclose(r["grad_norm"]["2"], r["grad_norm"]["1"], rtol=1e-4)
  np.testing.assert_allclose(r["grad_norm"]["pmap"], r["grad_norm"]["1"], rtol=1e-4)
  assert r["update_size"] > 1e-4
  assert r["param_diff_1_2"] < 1e-2 * r["update_size"]
  assert r["param_diff_1_pmap"] < 1e-2 * r["update_size"]
  # The 2-device run stopped at step 2; resume it here on 1 device.
  assert jax.device_count() == 1
  resumed = loop.train(small_config(num_steps=4), wd, verbose=False)
  assert resumed["step"] == 4


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def test_two_process_distributed_run(tmp_path):
  import subprocess
  import sys
  wd = str(tmp_path / "dist")
  port = _free_port()
  env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=REPO, **CACHE_ENV)
  env.pop("XLA_FLAGS", None)
  procs = [subprocess.Popen([sys.executable, "-m", "experiments.train", "--config=experiments/configs/hoi.py:tiny",
                             f"--workdir={wd}", "--config.train.num_steps=2", "--config.train.checkpoint_every=2",
                             *SMALL_FLAGS, f"--coordinator=127.0.0.1:{port}", "--num_processes=2",
                             f"--process_id={i}"], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True) for i in range(2)]
  outs = []
  for p in procs:
    try:
      outs.append(p.communicate(timeout=240))
    except subprocess.TimeoutExpired:
      for q in procs:
        q.kill()
      raise
  for p, (o, e) in zip(procs, outs):
    assert p.returncode == 0, e[-3000:]
  f0, f1 = (json.load(open(os.path.join(wd, f"final_metrics.process{i}.json"))) for i in range(2))
  assert f0["step"] == f1["step"] == 2
  assert f0["loss"] == f1["loss"]
  assert f0["param_abs_sum"] == f1["param_abs_sum"]
  assert "2 process(es)" in outs[0][0]


def test_tiny_model_learns_on_synthetic_data(tmp_path):
  c = small_config(num_steps=80, log_every=1, checkpoint_every=1000)
  c.optim.lr = 2e-3
  c.optim.ema_decay = 0.9
  loop.train(c, str(tmp_path / "learn"), verbose=False)
  losses = [json.loads(l)["loss"] for l in open(tmp_path / "learn" / "metrics.jsonl")]
  assert len(losses) == 80
  early, late = np.mean(losses[:10]), np.mean(losses[-10:])
  assert late < 0.7 * early, (early, late)


def test_paper_scale_cpu_warning_points_at_tiny():
  from experiments.configs import base
  msg = loop.cpu_warning(base.get_config("hoi", "paper"))
  assert jax.default_backend() != "cpu" or (msg and ":tiny" in msg)
