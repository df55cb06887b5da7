"""experiments.probe as a user runs it: several checkpoints of a run with one compiled sampler
and the same noise, coverage only, one-line errors."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
from helpers import save_untrained_run, tiny_run_config

from experiments import probe
from uniinter_jax.eval import probes


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  wd = str(tmp_path_factory.mktemp("run"))
  cfg = tiny_run_config("hoi", 8)
  save_untrained_run(wd, cfg, step=1)
  save_untrained_run(wd, cfg, step=2, ema_offset=0.05)  # other weights at step 2
  return wd


def _run(workdir, out, *args):
  return probe.main(["probe", f"--workdir={workdir}", f"--out={out}", "--num_conditions=1", "--num_samples=3",
                     "--num_steps=2", "--eta=1.0", *args])


def test_checkpoints_share_the_noise_and_differ_by_their_weights(workdir, tmp_path):
  assert _run(workdir, tmp_path / "both", "--checkpoints=1,2", "--coverage_only", "--tasks=hoi") == 0
  runs = json.load(open(tmp_path / "both" / "probe.json"))["runs"]
  assert [r["step"] for r in runs] == [1, 2]
  for r in runs:
    assert set(r["tasks"]) == {"hoi"}
    row = r["tasks"]["hoi"]
    assert "teacher_forced" not in row and "noise_sensitivity_cm" not in row
    (cond,) = row["probe"]["per_condition"]
    assert len(cond["fractions"]) == 2 and abs(sum(cond["fractions"]) - 1.0) < 1e-9
    lo, hi = row["probe"]["min_fraction_interval"]  # of the rarer mode's count in 3 samples
    assert (lo, hi) == pytest.approx(probes.binomial_interval(round(3 * row["probe"]["min_fraction"]), 3))
  p1, p2 = (r["tasks"]["hoi"]["probe"] for r in runs)
  assert p1["nearest_mode_cm"] != p2["nearest_mode_cm"]  # step 2's weights were used
  # step 2 alone: the same figures as step 2 after step 1 (same key, its own weights)
  assert _run(workdir, tmp_path / "two", "--checkpoints=2", "--coverage_only", "--tasks=hoi") == 0
  (alone,) = json.load(open(tmp_path / "two" / "probe.json"))["runs"]
  q = alone["tasks"]["hoi"]["probe"]
  np.testing.assert_allclose(q["nearest_mode_cm"], p2["nearest_mode_cm"], rtol=1e-5)
  np.testing.assert_allclose(q["sample_diversity_cm"], p2["sample_diversity_cm"], rtol=1e-5)
  md = open(tmp_path / "two" / "probe.md").read()
  assert "### " + os.path.basename(workdir) + " (step 2" in md and "per condition" in md


def test_chunk_sets_the_pairs_per_call_not_the_results(workdir, tmp_path):
  # 3 samples of 1 condition: in calls of 1 pair and in one call of 3, each pair its own key
  for name, chunk in (("one", 1), ("all", 3)):
    assert _run(workdir, tmp_path / name, "--coverage_only", "--tasks=hoi", f"--chunk={chunk}") == 0
  one, every = (json.load(open(tmp_path / n / "probe.json")) for n in ("one", "all"))
  assert (one["settings"]["chunk"], every["settings"]["chunk"]) == (1, 3)
  p1, p3 = (r["runs"][0]["tasks"]["hoi"]["probe"] for r in (one, every))
  # the same samples to float rounding: XLA may fuse a batch of 1 and of 3 apart (1e-5 relative,
  # far below the 0.1 % one sample of three moved to another mode would shift these figures)
  np.testing.assert_allclose(p1["sample_diversity_cm"], p3["sample_diversity_cm"], rtol=1e-5)
  np.testing.assert_allclose(p1["nearest_mode_cm"], p3["nearest_mode_cm"], rtol=1e-5)
  assert p1["per_condition"][0]["fractions"] == p3["per_condition"][0]["fractions"]


def test_default_is_the_latest_checkpoint_with_the_teacher_forced_curve(workdir, tmp_path):
  assert _run(workdir, tmp_path, "--num_windows=1") == 0
  (r,) = json.load(open(tmp_path / "probe.json"))["runs"]
  assert r["step"] == 2
  row = r["tasks"]["hoi"]
  # the tiny config's chain has 50 steps: the curve stops at t = 20, the sensitivity at t = 10
  assert sorted(int(t) for t in row["teacher_forced"]) == [t for t in probe.TEACHER_FORCED_TS if t < 50] == [1, 2, 5, 10, 20]
  assert sorted(int(t) for t in row["noise_sensitivity_cm"]) == [10]
  assert r["snr"]["t"] == [1, 2, 5, 10, 20]


@pytest.mark.parametrize("args, start", [
    (["--checkpoints=7"], "--checkpoints: step: no checkpoint 7"),
    (["--checkpoints=last"], "--checkpoints: expected checkpoint steps (integers), got 'last'"),
    (["--tasks=hhi"], "--tasks: expected a subset of the run's probe tasks hoi, got hhi"),
    (["--num_samples=x"], "--num_samples:"),
    (["--sliding=10:x"], "--sliding: expected steps:eta pairs such as 10:0,50:1"),
    (["--sliding=0:1"], "--sliding: expected steps:eta pairs"),
    (["--chunk=0"], "--chunk: expected >= 1, got 0"),
])
def test_errors_are_one_line(workdir, tmp_path, capsys, args, start):
  assert _run(workdir, tmp_path, "--coverage_only", *args) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and err[0].startswith(start), err


def test_workdir_is_required(tmp_path, capsys):
  assert probe.main(["probe"]) == 2
  assert capsys.readouterr().err.startswith("--workdir: required")
  assert probe.main(["probe", f"--workdir={tmp_path / 'none'}"]) == 2
  assert "no such directory" in capsys.readouterr().err


def test_sliding_reports_the_data_the_teacher_forced_x0_and_each_sampler(workdir, tmp_path):
  assert _run(workdir, tmp_path, "--coverage_only", "--sliding=2:0,2:1", "--sliding_sequences=1") == 0
  (r,) = json.load(open(tmp_path / "probe.json"))["runs"]
  sl = r["tasks"]["hoi"]["sliding"]
  assert sl["data"]["accel_ratio"] == 1.0 and sl["data"]["foot_sliding"] >= 0
  assert sorted(int(t) for t in sl["teacher_forced"]) == [1, 10, 20]  # SLIDING_TS within the 50-step chain
  assert [(s["num_steps"], s["eta"]) for s in sl["samplers"]] == [(2, 0.0), (2, 1.0)]
  assert "foot sliding by source" in open(tmp_path / "probe.md").read()
