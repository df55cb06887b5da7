"""The entry points as a user runs them: one-line errors (exit 2, no traceback), --help examples."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from helpers import save_untrained_run, tiny_run_config

from experiments import _cli

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(*args, timeout=300):
  return subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  wd = str(tmp_path_factory.mktemp("run"))
  save_untrained_run(wd, tiny_run_config("hoi", 8), step=1)
  return wd


def assert_one_line(out, *starts):
  assert out.returncode == 2, (out.returncode, out.stdout[-500:], out.stderr[-2000:])
  assert "Traceback" not in out.stderr, out.stderr
  lines = out.stderr.strip().splitlines()
  assert len(lines) == 1, out.stderr
  assert any(lines[0].startswith(s) for s in starts), lines[0]
  return lines[0]


@pytest.mark.parametrize("args, start", [
    (["--config=hio"], "--config: expected one of hoi|hhi|hsi|unified"),
    (["--config=hoi:huge"], "--config: scale 'huge' unknown"),
    (["--config=nowhere.py:tiny"], "--config: expected one of"),
    (["--config=hoi:tiny", "--config.train.num_steps=abc"], "--config.train.num_steps:"),
    (["--config=hoi:tiny", "--memory_limit=lots"], "--memory_limit: expected auto, off or a positive size"),
    (["--config=hoi:tiny", "--workdirr=x"], "Unknown command line flag 'workdirr'"),
    (["--config=hoi:tiny", "--config.train.num_microbatches=3", "--config.data.text_encoder=hash"],
     "--config.train.num_microbatches: expected a divisor of train.batch_size"),
])
def test_train_errors(tmp_path, args, start):
  line = assert_one_line(run("experiments.train", *args, f"--workdir={tmp_path / 'w'}"), start)
  assert "--" in line


def test_sample_evaluate_benchmark_errors(workdir, tmp_path):
  assert_one_line(run("experiments.sample"), "--workdir: required")
  assert_one_line(run("experiments.sample", f"--workdir={workdir}", "--num_samples=many"), "--num_samples:")
  assert_one_line(run("experiments.sample", f"--workdir={workdir}", "--formats=npz,avi", "--quiet"), "--formats:")
  assert_one_line(run("experiments.sample", f"--workdir={workdir}", "--split=test", "--task=hhi", "--quiet"),
                  "--task/--dataset: no dataset of the run matches")
  assert_one_line(run("experiments.evaluate"), "--workdir: required")
  assert_one_line(run("experiments.evaluate", f"--workdir={tmp_path / 'none'}"), "--workdir: expected a training run")
  assert_one_line(run("experiments.evaluate", f"--workdir={workdir}", "--num_samples=0"),
                  "--num_samples: expected >= 1, got 0")
  assert_one_line(run("experiments.evaluate", f"--workdir={workdir}", "--tasks=dance"), "--tasks: expected a subset")
  assert_one_line(run("experiments.benchmark"), "suite: expected one of ops|model|train|data|step|gpu")
  assert_one_line(run("experiments.benchmark", "train", "--steps=0"),
                  "python -m experiments.benchmark train: --steps: expected an integer >= 1, got '0'")
  assert_one_line(run("experiments.benchmark", "gpu", "--scale=huge"), "python -m experiments.benchmark gpu: --scale:")


@pytest.mark.parametrize("args", [["experiments.train"], ["experiments.sample"], ["experiments.evaluate"],
                                  ["experiments.benchmark"], ["experiments.benchmark", "step"],
                                  ["experiments.probe"], ["experiments.hsi_reference"]])
def test_help_shows_examples(args):
  out = run(*args, "--help")
  assert out.returncode == 0 and out.stderr == "", out.stderr
  assert "Examples:" in out.stdout and f"python -m {args[0]}" in out.stdout.split("Examples:")[1]


def test_spacing_flag_values_are_the_samplers():
  from uniinter_jax import diffusion
  assert _cli.DDIM_SPACINGS == diffusion.SPACINGS  # the --spacing of evaluate, probe and sample


def test_config_names_resolve_beside_files():
  path, name = _cli.resolve_config("hoi")
  assert name == "hoi:paper" and path == os.path.join(_cli.CONFIG_DIR, "hoi.py") + ":paper"
  for task in _cli.CONFIG_NAMES:
    for scale in _cli.SCALES:
      path, name = _cli.resolve_config(f"{task}:{scale}")
      assert name == f"{task}:{scale}" and os.path.isfile(path.rsplit(":", 1)[0])
  rel = os.path.join("experiments", "configs", "hhi.py")
  cwd = os.getcwd()
  try:
    os.chdir(REPO)
    assert _cli.resolve_config(f"{rel}:tiny") == (f"{rel}:tiny", "hhi:tiny")
  finally:
    os.chdir(cwd)
  argv, name = _cli.expand_config_flag(["prog", "--config", "unified:small", "--config.seed=1"])
  assert argv == ["prog", "--config", os.path.join(_cli.CONFIG_DIR, "unified.py") + ":small", "--config.seed=1"]
  assert name == "unified:small"


def test_train_default_workdir_and_config_names(monkeypatch, tmp_path):
  """`--config=hhi:tiny` without --workdir trains into runs/hhi_tiny (relative to the cwd)."""
  from experiments import train as train_cli
  from uniinter_jax.train import loop
  seen = {}

  def fake_train(config, workdir, **kw):
    seen.update(config=config, workdir=workdir, **kw)
    return {"step": 0, "metrics": {}, "state": None}

  monkeypatch.setattr(loop, "train", fake_train)
  assert train_cli.main(["train", "--config=hhi:tiny", "--config.train.num_steps=7", "--memory_limit=2GB"]) == 0
  assert seen["workdir"] == os.path.join("runs", "hhi_tiny")
  assert seen["config"].task == "hhi" and seen["config"].scale == "tiny" and seen["config"].train.num_steps == 7
  assert seen["memory_check"] and seen["memory_limit_bytes"] == 2 << 30
  assert train_cli.main(["train", "--config=unified", "--memory_limit=off"]) == 0
  assert seen["workdir"] == os.path.join("runs", "unified_paper") and seen["config"].scale == "paper"
  assert not seen["memory_check"]


def _run_config(path, **sections):
  os.makedirs(path, exist_ok=True)
  with open(os.path.join(path, "config.json"), "w") as f:
    json.dump(sections, f)
  return str(path)


def test_the_sampler_defaults_to_the_runs_config(tmp_path):
  from experiments.configs import base
  recipe = _run_config(tmp_path / "recipe", **base.get_config("hoi", "tiny").to_dict())
  assert _cli.sampler_settings(recipe) == (5, 1.0)
  assert _cli.sampler_settings(recipe, num_steps=100) == (100, 1.0)  # a flag overrides its own field only
  assert _cli.sampler_settings(recipe, eta=0.0) == (5, 0.0)
  official = _run_config(tmp_path / "official", **base.get_config("hhi", "official").to_dict())
  assert _cli.sampler_settings(official) == (100, 0.0)
  # A run written before configs had a sampling section: its task and scale's config.
  older = base.get_config("hsi", "tiny").to_dict()
  del older["sampling"]
  assert _cli.sampler_settings(_run_config(tmp_path / "older", **older)) == (5, 1.0)
  unknown = _run_config(tmp_path / "unknown", task="dance", scale="tiny")
  with pytest.raises(ValueError, match=r"^--num_steps: .*no sampling section.*'dance'"):
    _cli.sampler_settings(unknown)
  assert _cli.sampler_settings(unknown, num_steps=3, eta=0.5) == (3, 0.5)


def test_evaluate_uses_the_runs_sampler_unless_told(workdir, tmp_path):
  from experiments import evaluate
  for args, want in (([], (5, 1.0)), (["--num_steps=2", "--eta=0"], (2, 0.0))):
    out = tmp_path / ("given" if args else "default")
    assert evaluate.main(["evaluate", f"--workdir={workdir}", "--num_sequences=1", "--num_samples=1",
                          f"--out={out}", "--name=e", *args]) == 0
    settings = json.loads((out / "e.json").read_text())["settings"]
    assert (settings["num_steps"], settings["eta"]) == want
