"""The configs are the evidence: `:official` is the official code's run, `:paper` the paper's
setting with the grid-independent fixes, `:tiny` the measured generative recipe."""
from __future__ import annotations

import pytest

from experiments.configs import base
from uniinter_jax.losses import LossConfig
from uniinter_jax.models import get_preset

TASKS = tuple(base.TASK_MIX)


def _flat(d, prefix=""):
  out = {}
  for k, v in d.items():
    if isinstance(v, dict):
      out.update(_flat(v, f"{prefix}{k}."))
    else:
      out[prefix + k] = tuple(v) if isinstance(v, list) else v
  return out


# The official code's values (github Darkdawner/Uni-Inter: configs/config.py, train.py,
# train.sh, models/diffusion.py, models/UNet4D.py), each with where it is set.
OFFICIAL = {
    "model.grid_shape": (48, 48, 48),  # config.py grid_size
    "model.num_frames": 40,  # config.py max_frames
    "model.num_joints": 22,  # train.py motion_size (40, 22, 48, 48, 48)
    "model.widths": (128, 256, 512, 1024),  # UNet4D base_channel 128, x2 per level
    "model.cond_widths": (128, 256, 512, 1024, 2048),  # UNet4D condition pyramid
    "model.cond_kernel": 5,
    "model.time_dim": 512,  # UNet4D(t_dim=512)
    "model.text_dim": 512,  # CLIP ViT-B/32
    "model.num_groups": 8,
    "model.num_heads": 1,
    "model.attention_levels": (1, 2, 3),
    "model.input_skip": "none",
    "model.representation": "heatmap",
    "model.dropout": 0.0,
    "diffusion.num_steps": 1000,  # config.py noise_steps
    "diffusion.schedule": "cosine",  # config.py scheduler
    "diffusion.sigma": 3.0,  # train.py GaussianVoxel(sigma=3)
    "diffusion.target_scale": 1.0,  # x0 = the normalised heatmap itself
    "diffusion.target_norm": "sum",
    "diffusion.heatmap_eps": 1e-8,  # exp(...) / (sum + 1e-8)
    "diffusion.p_drop_uiv": 0.0,  # no condition dropout
    "diffusion.p_drop_text": 0.0,
    "loss.variant": "official",  # train.py: MSE + L1 terms
    "loss.units": "voxels",
    "loss.rec_weight": 1e6,  # 1000000 * (MSE + L1) of the heatmaps
    "loss.pos_weight": 1.0,
    "loss.vel_weight": 1.0,
    "loss.sk_weight": 1.0,
    "loss.ori_weight": 10.0,  # losses = loss_recover + 10 * loss_normal + loss_voxel_grid
    "loss.rec_norm": "mean",
    "optim.lr": 3e-5,  # config.py base_lr
    "optim.end_lr": 0.0,  # LambdaLR 1 - iteration / max_iter
    "optim.warmup_steps": 0,  # config.py warm_up_iters
    "optim.b1": 0.9,  # helpers.py Adam betas
    "optim.b2": 0.999,
    "optim.eps": 1e-8,
    "optim.clip_norm": 0.0,  # no clipping
    "optim.ema": "constant",
    "optim.ema_decay": 0.0,  # no EMA: the sampled weights are the trained ones
    "train.num_steps": 500_000,  # config.py max_iter
    "sampling.num_steps": 100, "sampling.eta": 0.0,  # DDIM, 100 steps, eta 0
    "train.batch_size": 16,  # config.py batch_size 4 per process, train.sh 4 processes
    "train.checkpoint_every": 3000,  # config.py save_freq
    "data.mixing": "official",  # mixed_dataset.py: the datasets' repeats
    "data.random_crop": False,  # the official start frame
    "data.yaw_augment": True,  # random yaw
    "data.mirror_prob": 0.0,
    "data.canonical_heading": False,
    "data.text_encoder": "clip",  # clip.load("ViT-B/32")
}

# The paper's stated setting (Sec. 4, implementation details) and the fixes `:paper` adds.
PAPER = {
    "train.batch_size": 32, "optim.lr": 3e-5, "train.num_steps": 500_000, "diffusion.sigma": 3.0,
    "model.grid_shape": (48, 48, 48), "model.num_frames": 40, "loss.variant": "paper", "loss.units": "metres",
    "loss.rec_weight": 1.0, "loss.pos_weight": 0.1, "loss.vel_weight": 0.1, "loss.sk_weight": 0.1,
    "loss.ori_weight": 1.0, "data.mixing": "task",
    # the fixes whose argument holds on any grid
    "diffusion.target_norm": "l2", "loss.rec_norm": "target", "model.input_skip": "jointwise",
}

# The generative recipe: the runs d2 / d3 of docs/results.md, measured with these fields.
RECIPE = {
    "train.num_steps": 4800, "train.checkpoint_every": 800, "train.keep_checkpoints": 6, "train.batch_size": 4,
    "model.input_skip": "jointwise", "model.input_skip_blend": "mixture", "model.grid_shape": (16, 16, 16),
    "model.num_frames": 16, "model.widths": (16, 32), "data.mirror_prob": 0.0, "data.canonical_heading": True,
    "data.synthetic_sequences": 256, "data.random_crop": True, "optim.ema": "power", "optim.ema_gamma": 6.94,
    "optim.lr": 1e-3, "optim.clip_norm": 1.0, "diffusion.sigma": 1.0, "diffusion.target_norm": "l2",
    "loss.rec_norm": "target", "loss.ori_weight": 0.1, "loss.variant": "paper", "seed": 0,
    "sampling.num_steps": 5, "sampling.eta": 1.0,
}


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("scale, want", [("official", OFFICIAL), ("paper", PAPER), ("tiny", RECIPE)])
def test_config_values(task, scale, want):
  got = _flat(base.get_config(task, scale).to_dict())
  wrong = {k: (got.get(k, "<missing>"), v) for k, v in want.items() if got.get(k, "<missing>") != v}
  assert not wrong, wrong
  assert got["data.tasks"] == base.TASK_MIX[task] and got["name"] == f"{task}:{scale}"


def test_the_official_config_builds_the_official_loss():
  from uniinter_jax.run.setup import loss_config
  c = base.get_config("hoi", "official")
  got = loss_config(c)
  assert got == LossConfig.official(fused=got.fused)
  c.loss.units = "metres"
  with pytest.raises(ValueError, match="config.loss.units: expected 'voxels' with loss.variant='official'"):
    loss_config(c)


def test_the_task_configs_differ_only_in_their_tasks():
  for scale in base.SCALES:
    ref = _flat(base.get_config("unified", scale).to_dict())
    for task in TASKS:
      got = _flat(base.get_config(task, scale).to_dict())
      diff = {k for k in ref if ref[k] != got.get(k)}
      assert diff == (set() if task == "unified" else {"name", "task", "data.tasks"}), (task, scale, diff)


def test_the_small_scale_is_the_recipe_with_the_small_preset():
  tiny, small = (_flat(base.get_config("unified", s).to_dict()) for s in ("tiny", "small"))
  preset = {f"model.{k}": (tuple(v) if isinstance(v, (list, tuple)) else v)
            for k, v in get_preset("small").__dict__.items() if k not in ("conv_impl", "attention_impl", "input_skip", "input_skip_blend",
                                                                          "attention_chunk_size",
                                                                          "attention_key_chunk_size")}
  assert {k: small[k] for k in preset} == preset
  for k in ("model.input_skip_blend", "data.canonical_heading", "data.synthetic_sequences", "optim.ema",
            "diffusion.target_norm", "loss.rec_norm", "train.num_steps"):
    assert small[k] == tiny[k], k


def test_scales_and_tasks_are_named_in_errors():
  with pytest.raises(ValueError, match=r"config scale: expected one of \('tiny', 'small', 'paper', 'official'\), "
                                       r"got 'huge'"):
    base.get_config("hoi", "huge")
  with pytest.raises(ValueError, match="config task: expected one of"):
    base.get_config("hoo", "tiny")


@pytest.mark.parametrize("scale", base.SCALES)
def test_every_scale_sets_up(scale):
  from uniinter_jax.run import Setup
  c = base.get_config("unified", scale)
  c.data.text_encoder = "hash"
  s = Setup.from_config(c)
  assert s.model.grid_shape == tuple(c.model.grid_shape) and s.sigma == c.diffusion.sigma
  assert (s.ema_gamma is not None) == (c.optim.ema == "power")
