from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from train_helpers import CACHE_ENV, REPO, SMALL_FLAGS


def _command(workdir, steps):
  return [sys.executable, "-m", "experiments.train", "--config=experiments/configs/hoi.py:tiny", f"--workdir={workdir}",
          *SMALL_FLAGS, f"--config.train.num_steps={steps}", "--config.train.checkpoint_every=100000"]


def test_sigterm_saves_a_checkpoint_and_the_rerun_resumes(tmp_path):
  env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=REPO, **CACHE_ENV)
  workdir = tmp_path / "run"
  proc = subprocess.Popen(_command(workdir, 100000), cwd=REPO, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
  metrics = workdir / "metrics.jsonl"
  deadline = time.time() + 240
  while time.time() < deadline and proc.poll() is None:
    if metrics.exists() and len(metrics.read_text().splitlines()) >= 2:
      break
    time.sleep(0.5)
  assert proc.poll() is None, proc.stdout.read()
  proc.send_signal(signal.SIGTERM)
  out, _ = proc.communicate(timeout=120)
  assert proc.returncode == 0, out
  final = json.loads((workdir / "final_metrics.process0.json").read_text())
  stopped = int(final["step"])
  assert 2 <= stopped < 100000
  steps = sorted(int(d) for d in os.listdir(workdir / "checkpoints") if d.isdigit())
  assert steps == [stopped], (steps, out)  # saved by the signal, not by checkpoint_every
  # The same command (two more steps) resumes from the saved step.
  again = subprocess.run(_command(workdir, stopped + 2), cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=240)
  assert again.returncode == 0, again.stdout + again.stderr
  assert f"step {stopped}" in again.stdout + again.stderr
  assert json.loads((workdir / "final_metrics.process0.json").read_text())["step"] == stopped + 2
