"""The memory check before the first step: XLA's analysis of the compiled step against a limit.

The selection logic runs on fake executables (exact byte counts); one test compiles the
tiny model's real step and trains it under a limit just below what one micro-batch needs;
the command-line test stops on a limit below the state itself (nothing compiled).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import types

import numpy as np
import pytest
from helpers import tiny_run_config

from uniinter_jax.train import memory

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MiB = 1 << 20


class FakeCompiled:
  def __init__(self, m, arg, out, temp, alias):
    self.m = m
    self._a = types.SimpleNamespace(argument_size_in_bytes=arg, output_size_in_bytes=out,
                                    temp_size_in_bytes=temp, alias_size_in_bytes=alias)

  def memory_analysis(self):
    return self._a


def fake_step(state, act_per_sample, batch, calls):
  """need(M) = state (args, donated: aliased with the outputs) + batch / M samples' activations."""
  def compile_step(m):
    calls.append(m)
    return FakeCompiled(m, arg=state + 1000, out=state + 8, temp=act_per_sample * (batch // m), alias=state)
  return compile_step


def test_compiled_bytes_is_args_plus_outputs_plus_temps_less_aliases():
  assert memory.compiled_bytes(FakeCompiled(1, 100, 40, 7, 30)) == 100 + 40 + 7 - 30


def test_configured_step_that_fits_is_kept_without_a_note():
  calls = []
  p = memory.plan(fake_step(10 * MiB, MiB, 32, calls), batch=32, num_microbatches=1, state_bytes=10 * MiB,
                  grad_bytes=2 * MiB, limit_bytes=100 * MiB)
  assert (p.num_microbatches, p.note, calls) == (1, None, [1])
  assert p.need_bytes == 10 * MiB + 1008 + 32 * MiB and p.compiled.m == 1


def test_fewest_microbatches_that_fit_are_chosen_and_said_in_one_line():
  calls = []
  # need(M) = 10 MiB + 1008 B + 32 / M MiB: M = 4 needs 18 MiB + 1008 B, M = 2 needs 26 MiB + ...
  p = memory.plan(fake_step(10 * MiB, MiB, 32, calls), batch=32, num_microbatches=1, state_bytes=10 * MiB,
                  grad_bytes=2 * MiB, limit_bytes=20 * MiB, scale="hoi:paper")
  assert p.num_microbatches == 4 and p.compiled.m == 4 and p.need_bytes == 18 * MiB + 1008
  assert calls == [1, 32, 4]  # configured, one sample per slice, then the predicted count, verified
  assert "\n" not in p.note and "num_microbatches=4" in p.note and "hoi:paper" in p.note
  assert "8 sample(s) per slice" in p.note and "20 MiB" in p.note


def test_a_configured_count_is_tried_first_and_counts_divide_the_batch():
  calls = []
  p = memory.plan(fake_step(0, MiB, 24, calls), batch=24, num_microbatches=2, state_bytes=0, grad_bytes=0,
                  limit_bytes=5 * MiB)
  # need(M) = 1008 B + 24 / M MiB <= 5 MiB: M = 6 (4 MiB); 5 does not divide 24.
  assert p.num_microbatches == 6 and calls == [2, 24, 6]


def test_nothing_fits_one_line_error_with_both_figures():
  calls = []
  with pytest.raises(memory.MemoryPlanError) as e:
    memory.plan(fake_step(10 * MiB, MiB, 8, calls), batch=8, num_microbatches=1, state_bytes=10 * MiB,
                grad_bytes=0, limit_bytes=10 * MiB + 5000, where="test budget", scale="hoi:paper")
  msg = str(e.value)
  assert calls == [1, 8] and "\n" not in msg
  assert "hoi:paper" in msg and "batch 8" in msg and "with 8 (one sample per slice)" in msg and "test budget" in msg
  assert e.value.min_need_bytes == 11 * MiB + 1008 and e.value.limit_bytes == 10 * MiB + 5000


def test_a_state_larger_than_the_limit_fails_without_compiling():
  calls = []
  with pytest.raises(memory.MemoryPlanError, match=r"state and one gradient alone need 12 MiB .*more than 11 MiB"):
    memory.plan(fake_step(10 * MiB, MiB, 8, calls), batch=8, num_microbatches=1, state_bytes=10 * MiB,
                grad_bytes=2 * MiB, limit_bytes=11 * MiB)
  assert calls == []


def test_parse_bytes_and_available_memory():
  assert memory.parse_bytes("12GB") == 12 << 30 and memory.parse_bytes("512 MiB") == 512 << 20
  assert memory.parse_bytes("1e3") == 1000 and memory.parse_bytes("1.5k") == 1536
  for bad in ("lots", "-1GB", "0", "12 parsecs"):
    with pytest.raises(ValueError, match=r"--memory_limit: expected auto, off or a positive size"):
      memory.parse_bytes(bad)
  avail, where = memory.available_bytes()
  assert avail > 0 and ("host memory" in where or "device memory" in where)


def test_real_tiny_step_trains_in_microbatches_under_a_limit(tmp_path, capsys):
  """A limit one byte below the whole-batch step's XLA figure: the check picks 2 micro-batches
  (batch 2), trains with them and records them in config.json."""
  from uniinter_jax.run import data as data_lib
  from uniinter_jax.train import loop, sharding
  from uniinter_jax.run.setup import Setup
  c = tiny_run_config("hoi", 8)
  c.train.batch_size, c.train.num_steps, c.train.checkpoint_every, c.train.log_every = 2, 1, 1, 1
  setup, mesh = Setup.from_config(c), sharding.make_mesh()
  loader, _ = data_lib.make_loader(c, batch_size=2)
  whole = loop.memory_plan(c, setup, mesh, loader, limit_bytes=1 << 40)
  loader.close()
  assert whole.num_microbatches == 1 and whole.note is None
  assert whole.need_bytes == memory.compiled_bytes(whole.compiled) > 0
  out = loop.train(c, str(tmp_path), verbose=False, memory_limit_bytes=whole.need_bytes - 1)
  said = capsys.readouterr().out
  note = [line for line in said.splitlines() if line.startswith("memory:")]
  assert len(note) == 1 and "num_microbatches=2" in note[0], said
  assert out["step"] == 1 and np.isfinite(out["metrics"]["loss"])
  with open(tmp_path / "config.json") as f:
    assert json.load(f)["train"]["num_microbatches"] == 2


def test_train_cli_stops_in_one_line_below_the_state(tmp_path):
  wd = tmp_path / "run"
  cmd = [sys.executable, "-m", "experiments.train", "--config=hoi:tiny", f"--workdir={wd}", "--memory_limit=1KB",
         "--config.data.text_encoder=hash", "--config.data.synthetic_sequences=2", "--quiet"]
  out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
  assert out.returncode == 2, out.stderr
  lines = out.stderr.strip().splitlines()
  assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
  assert lines[0].startswith("--config=hoi:tiny: memory: the hoi:tiny training state and one gradient alone need")
  assert "1 KiB" in lines[0] and "hoi:tiny is the smallest config" in lines[0]
  assert not os.path.exists(wd / "checkpoints")


def test_what_fits_names_the_smaller_configs(monkeypatch):
  from experiments import train as train_cli
  from experiments.configs import base
  from uniinter_jax.train import loop

  def fake_plan(config, setup, mesh, loader, *, limit_bytes=None):
    if config.scale == "small":
      raise memory.MemoryPlanError("too big", need_bytes=1, limit_bytes=0, min_need_bytes=1)
    return memory.Plan(2, None, 3 * MiB, 4 * MiB, "test", "note")

  monkeypatch.setattr(loop, "memory_plan", fake_plan)
  c = base.get_config("hoi", "paper")
  c.data.text_encoder = "hash"
  c.data.synthetic_sequences = 2
  msg = train_cli.what_fits(c, 4 * MiB)
  tiny_batch = base.get_config("hoi", "tiny").train.batch_size
  assert msg == f"; fits: --config=hoi:tiny (batch {tiny_batch}, 2 micro-batch(es), 3 MiB)"
  monkeypatch.setattr(loop, "memory_plan", lambda *a, **k: (_ for _ in ()).throw(
      memory.MemoryPlanError("x", need_bytes=1, limit_bytes=0, min_need_bytes=1)))
  assert train_cli.what_fits(c, 4 * MiB) == "; neither hoi:small nor hoi:tiny fits either"
