"""`python -m experiments.benchmark sampler`: the sampler's denoiser output against its
reference (the logits, then their softmax, the convolutions' taps summed in a loop, or the noise
drawn unfolded), end to
end at the tiny scale."""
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


def test_sampler_flags_are_checked():
  proc = subprocess.run([sys.executable, "-m", "experiments.benchmark", "sampler", "--rounds=0"], capture_output=True,
                        text=True, timeout=120)
  assert proc.returncode == 2 and "--batch and --rounds: expected >= 1, got 32 and 0" in proc.stderr, proc.stderr
