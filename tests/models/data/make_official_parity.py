"""Regenerate official_unet4d_parity.npz from the official PyTorch UNet4D (needs torch).

Usage (any Python with torch >= 1.13 and numpy):
  git -C <Uni-Inter repo> show HEAD:models/UNet4D.py > official_unet4d.py
  python tests/models/data/make_official_parity.py official_unet4d.py tests/models/data/official_unet4d_parity.npz

It instantiates the official class with its base widths 128 set to 8 (source substitution,
nothing else changed), in_channels (T) = 4, t_dim = 16, fills every state_dict tensor from
numpy's default_rng(0) in sorted-name order (`fill_state_dict`, mirrored by the test), runs it
on a 16^3 grid and stores the inputs' seed, and the out-conv logits at 4096 fixed voxels.
"""
from __future__ import annotations

import sys
import types

import numpy as np

SEED = 0
GRID, T, K, B, NUM_SAMPLES = 16, 4, 22, 2, 4096


def fill_state_dict(shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
  """Deterministic weights: weights ~ N(0, 1/fan_in), norm scales 1 + N(0, 0.1^2), biases N(0, 0.1^2)."""
  rng = np.random.default_rng(SEED)
  out = {}
  for name in sorted(shapes):
    shape = tuple(shapes[name])
    if name.endswith(".bias"):
      out[name] = 0.1 * rng.standard_normal(shape)
    elif len(shape) == 1:  # GroupNorm weight
      out[name] = 1.0 + 0.1 * rng.standard_normal(shape)
    else:
      out[name] = rng.standard_normal(shape) / np.sqrt(np.prod(shape[1:]))
    out[name] = out[name].astype(np.float32)
  return out


def make_inputs():
  """x f32[B, T, K, G, G, G], cond f32[B, T, G, G, G, 3], text f32[B, 512], t int[B], sample idx."""
  rng = np.random.default_rng(SEED + 1)
  x = rng.standard_normal((B, T, K, GRID, GRID, GRID)).astype(np.float32)
  cond = (rng.random((B, T, GRID, GRID, GRID, 3)) < 0.1).astype(np.float32)
  text = rng.standard_normal((B, 512)).astype(np.float32)
  t = np.array([7, 640], np.int64)
  idx = rng.choice(B * T * K * GRID ** 3, NUM_SAMPLES, replace=False)
  return x, cond, text, t, idx


def main(src_path: str, out_path: str) -> int:
  import torch
  src = open(src_path).read()
  patched = src.replace("self.base_channel = 128", "self.base_channel = 8").replace(
      "self.cond_out_channel = 128", "self.cond_out_channel = 8")
  assert patched != src
  mod = types.ModuleType("official_unet4d")
  exec(compile(patched, src_path, "exec"), mod.__dict__)
  model = mod.UNet4D(in_channels=T, t_dim=16).eval()
  sd = fill_state_dict({k: tuple(v.shape) for k, v in model.state_dict().items()})
  model.load_state_dict({k: torch.from_numpy(v) for k, v in sd.items()})
  x, cond, text, t, idx = make_inputs()
  captured = {}
  model.out.register_forward_hook(lambda m, i, o: captured.__setitem__("logits", o.detach()))
  with torch.no_grad():
    probs = model(torch.from_numpy(x), torch.from_numpy(cond), torch.from_numpy(text), torch.from_numpy(t))
  logits = captured["logits"].numpy().reshape(-1)
  np.savez_compressed(out_path, idx=idx, logits=logits[idx], probs=probs.numpy().reshape(-1)[idx],
                      num_params=sum(p.numel() for p in model.parameters()))
  print("wrote", out_path, "params", sum(p.numel() for p in model.parameters()))
  return 0


if __name__ == "__main__":
  sys.exit(main(*sys.argv[1:]))
