from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from uniinter_jax import skeleton as sk  # noqa: E402
from uniinter_jax.data.synthetic import SyntheticConfig, SyntheticDataset  # noqa: E402
from uniinter_jax.viz.plots import plot_sample, render_samples  # noqa: E402


def test_render_draws_every_bone_and_entity(tmp_path):
  hoi = SyntheticDataset(SyntheticConfig(sequences_per_task=2), "train", "hoi")[0]
  hhi = SyntheticDataset(SyntheticConfig(sequences_per_task=2), "train", "hhi")[0]
  fig = render_samples([hoi, hhi])
  axes = fig.axes
  assert len(axes) == 4
  # Subject: 4 frames x 21 bones; the HHI partner adds as many.
  assert len(axes[2].lines) == 4 * sk.NUM_BONES
  assert len(axes[3].lines) == 8 * sk.NUM_BONES
  assert len(axes[2].collections) >= 4  # object points at 4 frames
  # The drawn subject's pelvis at frame 0 in the side view is the data's (x, y).
  first_bone = axes[2].lines[0]
  np.testing.assert_allclose([first_bone.get_xdata()[0], first_bone.get_ydata()[0]],
                             hoi.joints[0, sk.BONES[0][0], [0, 1]], atol=1e-6)
  out = tmp_path / "f.png"
  fig.savefig(out)
  assert out.stat().st_size > 10_000
  with pytest.raises(ValueError, match="view"):
    plot_sample(axes[0], hoi, "front")
