"""Config switches reach the step: loss.fused and train.num_microbatches."""
from __future__ import annotations

import pytest

from train_helpers import small_config
from uniinter_jax.train import loop
from uniinter_jax.run.setup import Setup


@pytest.mark.parametrize("variant", ["paper", "official"])
def test_loss_fused_from_config(variant):
  c = small_config()
  c.loss.variant = variant
  c.loss.units = "voxels" if variant == "official" else "metres"  # the official terms are in voxels
  assert c.loss.fused == "auto" and Setup.from_config(c).loss.fused  # 'auto': fused on every backend
  c.loss.fused = False  # the dense reference stays selectable
  assert not Setup.from_config(c).loss.fused
  c.loss.fused = True
  loss = Setup.from_config(c).loss
  assert loss.fused and loss.variant == variant
  c.loss.fused = "sometimes"
  with pytest.raises(ValueError, match="config.loss.fused: expected true, false or 'auto', got 'sometimes'"):
    Setup.from_config(c)


def test_num_microbatches_reaches_the_step(tmp_path, monkeypatch):
  c = small_config(num_microbatches=3)  # batch 2 does not split in 3
  c.data.text_encoder = "hash"
  # The loop refuses it up front, naming the config field ...
  with pytest.raises(ValueError, match=r"train\.num_microbatches: expected a divisor of train\.batch_size = 2, got 3"):
    loop.train(c, str(tmp_path / "run"), verbose=False)
  # ... and without that check the value still reaches the step, which refuses it too.
  monkeypatch.setattr(loop, "check_train_config", lambda config: None)
  with pytest.raises(ValueError, match="num_microbatches: expected a divisor of the batch size 2, got 3"):
    loop.train(c, str(tmp_path / "run2"), verbose=False)


def test_log_grad_shares_writes_the_first_and_last_step(tmp_path):
  import json
  c = small_config(num_steps=3, checkpoint_every=3)
  c.data.text_encoder = "hash"
  assert not c.train.log_grad_shares  # off by default (it compiles a second program)
  c.train.log_grad_shares = True
  loop.train(c, str(tmp_path / "run"), verbose=False)
  with open(tmp_path / "run" / "grad_shares.jsonl") as f:
    rows = [json.loads(line) for line in f]
  assert [r["step"] for r in rows] == [0, 2]
  names = ("rec", "pos", "vel", "sk", "ori")
  for r in rows:
    assert sorted(k for k in r if k.startswith("grad_share_")) == sorted(f"grad_share_{n}" for n in names)
    assert abs(sum(r[f"grad_share_{n}"] for n in names) - 1.0) < 1e-5
    assert all(r[f"grad_norm_{n}"] >= 0 for n in names) and r["grad_norm_rec"] > 0
