"""Named denoiser presets: `get_preset(name) -> ModelConfig`.

  paper      the official UNet4D: 48^3, T = 40, K = 22, widths 128/256/512/1024,
             condition pyramid 128..2048, time 512, text 512; 764,205,392 parameters.
  paper_w16  every width / 8 (base 16), time embedding 512; 14,113,392 parameters.
  small      16^3, T = 16, widths 32/64/128 (bottleneck 2^3); ~1.7 s per batch-2 train step
             on 2 CPU cores.
  tiny       16^3, T = 16, widths 16/32 (bottleneck 4^3); ~1 s per batch-2 train step.

Exact parameter counts are asserted in tests/models/test_unet.py and listed in docs/model.md.
"""
from __future__ import annotations

from uniinter_jax.models.config import ModelConfig

PRESETS: dict[str, ModelConfig] = {
    "paper": ModelConfig(),
    "paper_w16": ModelConfig(
        widths=(16, 32, 64, 128),
        cond_widths=(16, 32, 64, 128, 256),
        time_dim=512,
    ),
    "small": ModelConfig(
        grid_shape=(16, 16, 16),
        num_frames=16,
        widths=(32, 64, 128),
        blocks_per_level=(1, 1, 1),
        attention_levels=(1, 2),
        cond_widths=(32, 64, 128, 256),
        time_dim=128,
        regression_hidden=256,
    ),
    "tiny": ModelConfig(
        grid_shape=(16, 16, 16),
        num_frames=16,
        widths=(16, 32),
        blocks_per_level=(1, 1),
        attention_levels=(1,),
        cond_widths=(16, 32, 64),
        time_dim=64,
        regression_hidden=128,
    ),
}


def preset_names() -> tuple[str, ...]:
  """The known preset names, sorted."""
  return tuple(sorted(PRESETS))


def get_preset(name: str, **overrides) -> ModelConfig:
  """The preset `name`, optionally with fields replaced (e.g. dtype='bfloat16', remat=True).

  Raises:
    ValueError: `name` is not a known preset (the message lists the known ones), or an
      override is not a ModelConfig field / is invalid.
  """
  if name not in PRESETS:
    raise ValueError(f"get_preset: unknown preset name {name!r}; known presets: {', '.join(preset_names())}")
  if not overrides:
    return PRESETS[name]
  known = set(ModelConfig.__dataclass_fields__)
  unknown = sorted(set(overrides) - known)
  if unknown:
    raise ValueError(f"get_preset: unknown ModelConfig field(s) {unknown}; known: {sorted(known)}")
  return PRESETS[name].replace(**overrides)
