"""`python -m experiments.benchmark official` on a tiny stand-in of the official
code: a package written here with the same interface as the official modules the command
imports (models.UNet4D / Diffusion, train.GaussianVoxel / motion_to_vec, utils.make_optimizer,
configs.cfg; train.py imports modules that are not installed, as the official one does).

The end-to-end test needs an interpreter with torch for the official side: $UNIINTER_TORCH_PYTHON
(or this interpreter, if it has torch); without one it is skipped and the torch-free tests
below still check the argument errors and the ratio arithmetic.
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import textwrap

import pytest

from experiments.benchmarks import official

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

STAND_IN = {
    "models/__init__.py": "from .UNet4D import UNet4D\nfrom .diffusion import Diffusion\n",
    "models/UNet4D.py": """
        import torch
        import torch.nn as nn

        class UNet4D(nn.Module):
            # the official constructor signature; base_channel / cond_out_channel fixed at 128
            def __init__(self, in_channels=40, cond_channels=3, t_dim=128):
                super().__init__()
                self.base_channel = 128
                self.cond_out_channel = 128
                self.input = in_channels * 22
                self.t_dim = t_dim
                self.text_proj = nn.Linear(512, t_dim)
                self.t_proj = nn.Linear(1, t_dim)
                self.cond_proj = nn.Conv3d(in_channels * 3, self.cond_out_channel, 1)
                self.enc = nn.Conv3d(self.input, self.base_channel, 1)
                self.film = nn.Linear(t_dim, self.base_channel)
                self.cond_film = nn.Conv3d(self.cond_out_channel, self.base_channel, 1)
                self.out = nn.Conv3d(self.base_channel, self.input, 1)

            def forward(self, x, cond, text_features, t):
                B, T, C, D, H, W = x.shape
                c = cond.permute(0, 5, 1, 2, 3, 4).reshape(B, -1, D, H, W)
                emb = self.t_proj(t.float()[:, None] / 1000.0) + self.text_proj(text_features)
                h = self.enc(x.reshape(B, -1, D, H, W)) * (1 + self.film(emb)[:, :, None, None, None])
                h = torch.relu(h + self.cond_film(self.cond_proj(c)))
                logits = self.out(h).reshape(B, T, C, -1)
                return torch.softmax(logits, dim=-1).reshape(B, T, C, D, H, W)
        """,
    "models/diffusion.py": """
        import math
        import torch

        class Diffusion:
            def __init__(self, noise_steps=1000, beta_start=1e-4, beta_end=0.02, motion_size=(120, 66),
                         device="cuda", ddim_timesteps=100, scheduler="Linear"):
                self.noise_steps, self.motion_size, self.ddim_timesteps = noise_steps, motion_size, ddim_timesteps
                s = torch.linspace(0, 1, noise_steps + 1)
                a = torch.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
                self.alpha_hat = (a / a[0])[1:].clamp(min=1e-4)
                self.seq = list(range(0, noise_steps, noise_steps // ddim_timesteps))

            def noise_motion(self, x, t):
                a = self.alpha_hat[t].reshape(-1, *([1] * (x.dim() - 1)))
                noise = torch.randn_like(x)
                return a.sqrt() * x + (1 - a).sqrt() * noise, noise

            def sample_timesteps(self, n):
                return torch.randint(low=1, high=self.noise_steps, size=(n,))

            def sample_ddim_pred_x0_sum(self, model, cond_voxel_grid, text_features, sample_num, noise=None,
                                        cond_out=False):
                model.eval()
                x = torch.randn((sample_num,) + tuple(self.motion_size))
                with torch.no_grad():
                    for i in reversed(range(self.ddim_timesteps)):
                        t = torch.full((sample_num,), self.seq[i] + 1, dtype=torch.long)
                        x0 = model(x, cond_voxel_grid, text_features, t)
                        a = self.alpha_hat[t].reshape(-1, 1, 1, 1, 1, 1)
                        x = a.sqrt() * x0 + (1 - a).sqrt() * (x - a.sqrt() * x0) / (1 - a).sqrt()
                return x0
        """,
    "train.py": """
        from configs import cfg
        from models import Diffusion, UNet4D
        from utils import make_optimizer
        from datasets import MixedDataset
        import clip
        import torch

        class GaussianVoxel(torch.nn.Module):
            def __init__(self, sigma=5.0):
                super().__init__()
                self.sigma = sigma

            def forward(self, voxel_indices):
                B, T, N, _ = voxel_indices.shape
                r = torch.arange(16)
                gx, gy, gz = [g[None, None, None].repeat(B, T, N, 1, 1, 1)
                              for g in torch.meshgrid(r, r, r, indexing="ij")]
                c = [voxel_indices[..., i][..., None, None, None] for i in range(3)]
                d = (gx - c[0]) ** 2 + (gy - c[1]) ** 2 + (gz - c[2]) ** 2
                return torch.exp(-d / (2 * self.sigma ** 2)), gx, gy, gz

        def motion_to_vec(motion):
            v = motion[:, :, 1:, :] - motion[:, :, :-1, :]
            n = torch.norm(v, dim=-1, keepdim=True)
            return v / (n + 1e-8), n
        """,
    "utils/__init__.py": """
        import torch

        def make_optimizer(cfg, parameters):
            return torch.optim.Adam(parameters, lr=cfg.base_lr, weight_decay=cfg.weight_decay)
        """,
    "configs/__init__.py": """
        class cfg:
            base_lr = 3e-5
            weight_decay = 0
            noise_steps = 1000
            ddim_timesteps = 100
            scheduler = "Cosine"
        """,
}


def _stand_in_params(width: int, frames: int) -> int:
  """Parameters of the stand-in UNet4D with base_channel = cond_out_channel = width."""
  c_in, t_dim = frames * 22, 512
  return ((512 * t_dim + t_dim) + (1 * t_dim + t_dim) + (3 * frames * width + width) + (c_in * width + width)
          + (t_dim * width + width) + (width * width + width) + (width * c_in + c_in))


def _torch_python():
  env = os.environ.get("UNIINTER_TORCH_PYTHON")
  if env:
    return env
  return sys.executable if importlib.util.find_spec("torch") is not None else None


def _write_stand_in(root) -> str:
  for rel, text in STAND_IN.items():
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text).lstrip())
  return str(root)


@pytest.mark.skipif(_torch_python() is None, reason="no interpreter with torch for the official side: "
                    "set UNIINTER_TORCH_PYTHON (e.g. a venv with `pip install torch numpy`)")
def test_official_command_on_a_stand_in(tmp_path):
  src = _write_stand_in(tmp_path / "official")
  out_json = tmp_path / "out.json"
  cmd = [sys.executable, "-m", "experiments.benchmark", "official", f"--src={src}", f"--python={_torch_python()}",
         "--scale=tiny", "--rounds=1", "--steps=1", "--ddim-steps=2", "--min-available-gb=0", f"--json={out_json}"]
  proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
  assert proc.returncode == 0, proc.stderr[-3000:]
  data = json.loads(out_json.read_text())
  records = data["records"]
  # alternation: per round, per case, official then ours, each a fresh process
  order = [(r["round"], r["case"], r["side"]) for r in records]
  assert order == [(0, c, s) for c in ("step", "ddim") for s in ("official", "ours")]
  assert len({r["pid"] for r in records}) == len(records)
  # both sides run in the parent's environment: the huge-page tunable where the machine takes it
  from experiments import _glibc
  assert (_glibc.TUNABLE in data["meta"]["glibc_tunables"]) == _glibc.wanted(
      {k: v for k, v in os.environ.items() if k != "GLIBC_TUNABLES"})
  # the machine the figures come from
  from experiments.benchmarks import _measure
  assert data["meta"]["cpu_model"] == _measure.cpu_model() and data["meta"]["cpu_model"] in proc.stdout
  for r in records:
    assert r["glibc_tunables"] == data["meta"]["glibc_tunables"], r
    assert r["maxrss_bytes"] > 50e6 and r["median_s"] > 0 and r["load_before"]
    if r["side"] == "official":
      # the width hook built base_channel = cond_out_channel = 16, not the stand-in's 128
      assert r["params"] == _stand_in_params(16, 16), r
      assert r["maxrss_bytes"] >= r["self_maxrss_bytes"] * 0.99
    else:
      assert r["compile_s"] > 0
      impl = r["implementation"]
      assert impl["conv_impl"] == "matmul" and impl["loss_fused"] is True and impl["conv_impl_setting"] == "auto"
      if r["case"] == "step":
        assert r["params"] == 1_086_400  # the tiny preset, config defaults
  summary = data["summary"]
  for case in ("step", "ddim"):
    s = summary[case]
    off = [r for r in records if r["case"] == case and r["side"] == "official"]
    ours = [r for r in records if r["case"] == case and r["side"] == "ours"]
    key = "per_call_s" if case == "ddim" else "median_s"
    assert s["official"]["median_s"] == pytest.approx(off[0][key]) and s["ours"]["median_s"] == pytest.approx(ours[0][key])
    assert s["time_ratio"] == pytest.approx(s["official"]["median_s"] / s["ours"]["median_s"])
    assert s["peak_ratio"] == pytest.approx(max(r["maxrss_bytes"] for r in off) / max(r["maxrss_bytes"] for r in ours))
  assert "| training step, batch 2 |" in proc.stdout and "| denoiser call, batch 1 (DDIM step) |" in proc.stdout
  assert "time ratio (median)" in proc.stdout and "our compile" in proc.stdout


def test_official_command_argument_errors(tmp_path):
  def run(*args):
    return subprocess.run([sys.executable, "-m", "experiments.benchmark", "official", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
  r = run()
  assert r.returncode == 2 and "--src: the official code's checkout is required" in r.stderr
  r = run(f"--src={tmp_path}")
  assert r.returncode == 2 and "--src: expected the official Uni-Inter checkout (models/UNet4D.py)" in r.stderr
  src = _write_stand_in(tmp_path / "o")
  r = run(f"--src={src}", "--cases=step,train")
  assert r.returncode == 2 and "--cases: expected a comma-separated subset of step,ddim, got 'step,train'" in r.stderr
  r = run(f"--src={src}", "--rounds=0")
  assert r.returncode == 2 and "--rounds: expected >= 1, got 0" in r.stderr


def test_summary_ratios():
  def rec(side, case, med, mn, rss, **kw):
    return dict(side=side, case=case, median_s=med, min_s=mn, maxrss_bytes=rss, **kw)
  records = [rec("official", "step", 30.0, 29.0, 16e9), rec("ours", "step", 10.0, 9.0, 4e9, compile_s=40.0),
             rec("official", "step", 34.0, 33.0, 15e9), rec("ours", "step", 12.0, 11.0, 5e9, compile_s=44.0),
             rec("official", "ddim", 10.0, 9.0, 2e9, per_call_s=2.0, ddim_steps=5),
             rec("ours", "ddim", 5.0, 4.0, 1e9, per_call_s=1.0, ddim_steps=5, compile_s=20.0)]
  s = official.summarise(records)
  assert s["step"]["official"]["median_s"] == 32.0 and s["step"]["ours"]["median_s"] == 11.0
  assert s["step"]["time_ratio"] == pytest.approx(32.0 / 11.0)
  assert s["step"]["min_ratio"] == pytest.approx(29.0 / 9.0)
  assert s["step"]["peak_ratio"] == pytest.approx(16e9 / 5e9)  # the largest peak of each side
  assert s["step"]["ours"]["compile_s"] == 42.0
  assert s["ddim"]["time_ratio"] == pytest.approx(2.0) and s["ddim"]["official"]["min_s"] == pytest.approx(9.0 / 5)
  assert official.summarise([rec("ours", "step", 1.0, 1.0, 1.0, compile_s=1.0)]) == {}
