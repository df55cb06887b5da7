"""The data root: `--config.data.root` or `$UNIINTER_DATA_ROOT` (the official code's variable).
A root that is set is never ignored: its layout picks the source, and a root that matches no
layout stops training with one line naming the folder."""
from __future__ import annotations

import os
import subprocess
import sys

import ml_collections
import pytest

from uniinter_jax.run import data as data_lib

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _config(root: str = "", source: str = "auto"):
  c = ml_collections.ConfigDict()
  c.data = ml_collections.ConfigDict({"root": root, "source": source})
  return c


def test_no_root_is_the_synthetic_benchmark(monkeypatch):
  monkeypatch.delenv("UNIINTER_DATA_ROOT", raising=False)
  assert data_lib.resolve_source(_config()) == ("synthetic", None)
  with pytest.raises(ValueError, match=r"data.source=official needs data.root \(or \$UNIINTER_DATA_ROOT\)"):
    data_lib.resolve_source(_config(source="official"))


@pytest.mark.parametrize("via", ["flag", "env"])
def test_a_root_that_matches_no_layout_is_an_error_naming_it(tmp_path, monkeypatch, via):
  empty = tmp_path / "empty"
  empty.mkdir()
  monkeypatch.setenv("UNIINTER_DATA_ROOT", str(empty) if via == "env" else "")
  with pytest.raises(ValueError) as e:
    data_lib.resolve_source(_config(str(empty) if via == "flag" else ""))
  msg = str(e.value)
  assert msg.startswith("data.root: ") and str(empty) in msg and "matches no data layout" in msg
  assert ("$UNIINTER_DATA_ROOT" in msg) == (via == "env")
  assert "data_splits/" in msg and "train.txt" in msg  # the layouts it looked for
  with pytest.raises(ValueError, match="is not a folder"):
    data_lib.resolve_source(_config(str(tmp_path / "missing")))


def test_the_layout_picks_the_source(tmp_path, monkeypatch):
  official, motion = tmp_path / "official", tmp_path / "motion"
  (official / "data_splits").mkdir(parents=True)
  (motion / "texts").mkdir(parents=True)
  (motion / "train.txt").write_text("000001\n")
  monkeypatch.setenv("UNIINTER_DATA_ROOT", str(official))
  assert data_lib.resolve_source(_config()) == ("official", str(official))
  assert data_lib.resolve_source(_config(str(motion))) == ("motion", str(motion))  # the flag wins
  assert data_lib.resolve_source(_config(source="synthetic")) == ("synthetic", None)  # asked for by name
  assert data_lib.detect_layout(str(tmp_path)) is None


@pytest.mark.parametrize("via", ["flag", "env"])
def test_training_on_an_empty_root_stops_with_one_line_naming_it(tmp_path, via):
  empty = tmp_path / "data"
  empty.mkdir()
  env = {**os.environ, "UNIINTER_DATA_ROOT": str(empty) if via == "env" else ""}
  args = [sys.executable, "-m", "experiments.train", "--config=hoi:tiny", f"--workdir={tmp_path / 'w'}",
          "--config.data.text_encoder=hash"] + ([f"--config.data.root={empty}"] if via == "flag" else [])
  out = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
  assert out.returncode == 2, (out.stdout[-500:], out.stderr[-2000:])
  lines = out.stderr.strip().splitlines()
  assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
  assert lines[0].startswith("--config.data.root: ") and str(empty) in lines[0], lines[0]
  assert not os.path.exists(tmp_path / "w" / "checkpoints")  # nothing trained
