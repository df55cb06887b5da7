"""The official code's side of `python -m experiments.benchmark official`.

Run by that command under the user's PyTorch interpreter (`--python`), one case per fresh
process; prints one JSON line. It imports the user's checkout of the official Uni-Inter code
(`--src`, github Darkdawner/Uni-Inter; its licence forbids copying it, so nothing of it is
copied here) and uses its classes as they are:

  models.UNet4D, models.Diffusion          the network and the diffusion (noising, DDIM)
  train.GaussianVoxel, train.motion_to_vec  the training targets and the bone vectors
  utils.make_optimizer, configs.cfg         Adam with the official settings

`train.py` imports its data loaders, CLIP, tensorboardX and tqdm at the top; the ones that are
missing (or, for `datasets`, always: its loaders need the datasets' own dependencies) are
replaced by empty placeholder modules before the import, since the step needs none of them.

Cases:
  step  one training iteration of the official loop (train.py `main`), on random inputs of the
        right shapes: Gaussian targets, normalisation, t ~ U[1, N), noising, forward, the
        official loss (position + velocity + bone direction + bone length, each MSE + L1 with
        its temporal difference, 10 x the first-frame normal term, 1e6 x (MSE + L1) of the
        heatmaps), backward, Adam step. Restated from the official loop, term for term.
  ddim  `Diffusion.sample_ddim_pred_x0_sum` for one sample, --ddim-steps model calls under
        torch.no_grad (the official sampler; per-call time = its time / steps).
The width: the official UNet4D fixes base_channel = cond_out_channel = 128; --width sets both
(a subclass redirects those two assignments), so --width 16 builds the paper_w16 model.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
import types

STUB_MODULES = ("clip", "tensorboardX", "tqdm")


class _Placeholder:
  def __init__(self, name):
    self._name = name

  def __call__(self, *a, **k):
    raise RuntimeError(f"{self._name} is a placeholder of the official benchmark; the step does not use it")

  def __getattr__(self, item):
    if item.startswith("__"):
      raise AttributeError(item)
    return _Placeholder(f"{self._name}.{item}")


def _stub(name: str) -> types.ModuleType:
  m = types.ModuleType(name)

  def attr(item):  # PEP 562: `from stub import X` gets a placeholder; dunders stay missing
    if item.startswith("__"):
      raise AttributeError(item)
    return _Placeholder(f"{name}.{item}")
  m.__getattr__ = attr
  import importlib.machinery
  m.__spec__ = importlib.machinery.ModuleSpec(name, None)
  return m


def load_official(src: str):
  """(models, train, utils, configs) modules of the official checkout at `src`."""
  src = os.path.abspath(src)
  for rel in ("models/UNet4D.py", "models/diffusion.py", "train.py"):
    if not os.path.isfile(os.path.join(src, rel)):
      raise SystemExit(f"--src: expected the official Uni-Inter checkout (with {rel}), got {src!r}")
  sys.path.insert(0, src)
  import importlib
  import importlib.util
  models = importlib.import_module("models")
  utils = importlib.import_module("utils")
  configs = importlib.import_module("configs")
  # Placeholders only while train.py imports (torch itself looks modules up later).
  stubs = [n for n in STUB_MODULES if importlib.util.find_spec(n) is None] + ["datasets"]
  saved = {n: sys.modules.get(n) for n in stubs}
  try:
    for n in stubs:
      sys.modules[n] = _stub(n)
    train = importlib.import_module("train")
  finally:
    for n, m in saved.items():
      if m is None:
        sys.modules.pop(n, None)
      else:
        sys.modules[n] = m
  return models, train, utils, configs


def make_model(models, width: int, frames: int):
  """models.UNet4D(in_channels=frames, t_dim=512) with base_channel = cond_out_channel = width."""
  base = models.UNet4D

  class Scaled(base):
    def __setattr__(self, name, value):
      if name in ("base_channel", "cond_out_channel") and value == 128:
        value = width
      super().__setattr__(name, value)

  Scaled.__name__ = f"UNet4D_w{width}"
  return Scaled(in_channels=frames, t_dim=512)


def _inputs(torch, batch: int, frames: int, joints: int, grid: int, seed: int = 0):
  g = torch.Generator().manual_seed(seed)
  lo, hi = 0.1 * grid, 0.9 * grid
  idx = lo + (hi - lo) * torch.rand(batch, frames, joints, 3, generator=g)
  valid = torch.ones(batch, frames, joints)
  cond = (torch.rand(batch, frames, grid, grid, grid, 3, generator=g) > 0.98).float()
  text = torch.randn(batch, 512, generator=g)
  return idx, valid, cond, text


def official_loss(torch, train, pred, heat, idx, valid, gx, gy, gz):
  """The official training loop's loss (train.py), restated term for term."""
  def mse_l1(a, b):
    d = a - b
    return d.square().mean() + d.abs().mean()

  def dt(a):
    return a[:, 1:] - a[:, :-1]

  px = (pred.sum(dim=(4, 5)) * gx[:, :, :, :, 0, 0]).sum(dim=3, keepdim=True)
  py = (pred.sum(dim=(3, 5)) * gy[:, :, :, 0, :, 0]).sum(dim=3, keepdim=True)
  pz = (pred.sum(dim=(3, 4)) * gz[:, :, :, 0, 0, :]).sum(dim=3, keepdim=True)
  motion = torch.cat([px, py, pz], dim=-1)
  m = valid.unsqueeze(-1)
  p, g = motion * m, idx * m
  rec = mse_l1(p, g) + mse_l1(dt(p), dt(g))
  (pd, pl), (gd, gl) = train.motion_to_vec(p), train.motion_to_vec(g)
  for a, b in ((pd, gd), (pl, gl)):
    rec = rec + mse_l1(a, b) + mse_l1(dt(a), dt(b))

  def normal(j):
    n = torch.cross(j[:, 0, 1] - j[:, 0, 0], j[:, 0, 2] - j[:, 0, 0], dim=-1)
    return n / (torch.norm(n, dim=-1, keepdim=True) + 1e-8)

  ori = (1 - torch.nn.functional.cosine_similarity(normal(motion), normal(idx), dim=-1)).mean()
  mv = m.unsqueeze(-1).unsqueeze(-1)
  vox = 1e6 * mse_l1(pred * mv, heat * mv)
  return rec + 10 * ori + vox


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("case", choices=("step", "ddim"))
  p.add_argument("--src", required=True)
  p.add_argument("--width", type=int, default=16)
  p.add_argument("--frames", type=int, default=40)
  p.add_argument("--grid", type=int, default=48)
  p.add_argument("--batch", type=int, default=2)
  p.add_argument("--steps", type=int, default=3, help="timed repeats after one warm-up")
  p.add_argument("--ddim-steps", type=int, default=5)
  p.add_argument("--threads", type=int, default=0, help="torch threads (0: os.cpu_count())")
  a = p.parse_args(argv)
  import torch
  torch.set_num_threads(a.threads or os.cpu_count())
  torch.manual_seed(0)
  models, train, utils, configs = load_official(a.src)
  model = make_model(models, a.width, a.frames)
  out = {"side": "official", "case": a.case, "torch": torch.__version__, "threads": torch.get_num_threads(),
         "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""),
         "params": int(sum(q.numel() for q in model.parameters())), "model": type(model).__name__}
  joints = 22
  times = []
  if a.case == "step":
    batch = a.batch
    cfg = configs.cfg
    diffusion = models.Diffusion(noise_steps=cfg.noise_steps, motion_size=(a.frames, joints, a.grid, a.grid, a.grid),
                                 device="cpu", ddim_timesteps=cfg.ddim_timesteps, scheduler=cfg.scheduler)
    gauss = train.GaussianVoxel(sigma=3)
    optimizer = utils.make_optimizer(cfg, model.parameters())
    idx, valid, cond, text = _inputs(torch, batch, a.frames, joints, a.grid)
    model.train()

    def step():
      heat, gx, gy, gz = gauss(idx)
      heat = heat / (heat.sum(dim=(3, 4, 5), keepdim=True) + 1e-8)
      optimizer.zero_grad()
      t = diffusion.sample_timesteps(batch)
      x_t, _ = diffusion.noise_motion(heat, t)
      pred = model(x_t, cond, text, t)
      loss = official_loss(torch, train, pred, heat, idx, valid, gx, gy, gz)
      loss.backward()
      optimizer.step()
      return float(loss.detach())
  else:
    batch = 1
    diffusion = models.Diffusion(noise_steps=1000, motion_size=(a.frames, joints, a.grid, a.grid, a.grid),
                                 device="cpu", ddim_timesteps=a.ddim_steps, scheduler="Cosine")
    _, _, cond, text = _inputs(torch, 1, a.frames, joints, a.grid)

    def step():
      x0 = diffusion.sample_ddim_pred_x0_sum(model, cond, text, 1)
      return float(x0.sum())
  t0 = time.perf_counter()
  out["first_value"] = step()
  out["first_s"] = time.perf_counter() - t0
  for _ in range(a.steps):
    t0 = time.perf_counter()
    out["value"] = step()
    times.append(time.perf_counter() - t0)
  out.update(times_s=times, min_s=min(times), median_s=statistics.median(times), batch=batch,
             self_maxrss_bytes=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
  if a.case == "ddim":
    out["ddim_steps"] = a.ddim_steps
    out["per_call_s"] = out["median_s"] / a.ddim_steps
  print(json.dumps(out))
  return 0


if __name__ == "__main__":
  sys.exit(main())
