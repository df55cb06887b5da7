"""`python -m experiments.benchmark sampler`: the sampler's denoiser output against its
reference (the logits, then their softmax, the convolutions' taps summed in a loop, the noise
drawn unfolded, or the pairs in one call), end to end at the tiny scale."""
import dataclasses
import json
import subprocess
import sys

import pytest


@pytest.mark.parametrize("reference", ["logits", "looped-taps", "transposed-noise"])
def test_sampler_command_on_the_tiny_sample(tmp_path, reference):
  out = tmp_path / "sampler.json"
  cmd = [sys.executable, "-m", "experiments.benchmark", "sampler", "--scale=tiny", "--batch=1", "--ddim-steps=2",
         "--rounds=2", f"--json={out}", f"--reference={reference}"]
  proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
  assert proc.returncode == 0, proc.stderr[-3000:]
  rep = json.loads(out.read_text())
  assert rep["reference"] == reference and rep["batch"] == 1 and rep["ddim_steps"] == 2
  assert rep["eta"] == 1.0  # the recipe's eta
  assert set(rep["times_s"]) == {"ours", "reference"} and all(len(v) == 2 for v in rep["times_s"].values())
  assert rep["ratio"] == pytest.approx(rep["median_s"]["reference"] / rep["median_s"]["ours"])
  # the same sample to float rounding: 1 mm is far below any wrong distribution's shift
  assert 0.0 <= rep["max_joint_diff_m"] < 1e-3
  if reference == "transposed-noise":  # the same noise values: the same program up to its fusions
    assert rep["max_joint_diff_m"] < 1e-5
  if reference == "looped-taps":
    # the taps are summed in the same order, so only a consumer fused differently (a contracted
    # multiply-add) can round apart: float32 rounding of metre-scale joints, far below 10 um
    assert rep["max_joint_diff_m"] < 1e-5
  assert "reference / ours:" in proc.stdout and "| ours |" in proc.stdout and "| reference |" in proc.stdout


def test_sampler_command_times_generator_chunks(tmp_path):
  # Generator.sample of the same 4 pairs (4 test windows, 1 sample each) in calls of 2 and in one of 4
  out = tmp_path / "chunk.json"
  cmd = [sys.executable, "-m", "experiments.benchmark", "sampler", "--scale=tiny", "--reference=chunk", "--batch=2",
         "--reference-batch=4", "--ddim-steps=2", "--rounds=2", f"--json={out}"]
  proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
  assert proc.returncode == 0, proc.stderr[-3000:]
  rep = json.loads(out.read_text())
  assert (rep["reference"], rep["batch"], rep["reference_batch"], rep["ddim_steps"]) == ("chunk", 2, 4, 2)
  assert all(len(v) == 2 for v in rep["times_s"].values())
  # each pair draws from its own key whatever call it lands in: the same joints to float rounding
  assert 0.0 <= rep["max_joint_diff_m"] < 1e-5
  assert "reference chunk (4 pairs)" in proc.stdout and "warm-up (compile included)" in proc.stdout


def test_sampler_default_batch_is_evaluates_chunk():
  from experiments import _cli, evaluate, probe
  from experiments.benchmarks import floor
  from uniinter_jax.eval import report
  from uniinter_jax.generate import DEFAULT_CHUNK, Generator
  assert evaluate.FLAGS["chunk"].default == probe.FLAGS["chunk"].default == report.Settings().chunk == DEFAULT_CHUNK
  assert _cli.CHUNK_DEFAULT == DEFAULT_CHUNK
  assert {f.name: f.default for f in dataclasses.fields(Generator)}["chunk"] == DEFAULT_CHUNK
  assert floor.DEFAULT_BATCH[("ddim", "tiny")] == DEFAULT_CHUNK


def test_sampler_flags_are_checked():
  proc = subprocess.run([sys.executable, "-m", "experiments.benchmark", "sampler", "--rounds=0"], capture_output=True,
                        text=True, timeout=120)
  assert proc.returncode == 2 and "--batch and --rounds: expected >= 1, got 8 and 0" in proc.stderr, proc.stderr
  proc = subprocess.run([sys.executable, "-m", "experiments.benchmark", "sampler", "--reference=chunk",
                         "--reference-batch=6"], capture_output=True, text=True, timeout=120)
  assert proc.returncode == 2 and "--reference-batch: expected a positive multiple of 4, got 6" in proc.stderr
