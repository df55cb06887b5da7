"""The shared hand-contact rule (`uniinter_jax.contact`): below both the metrics and the readers."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from uniinter_jax import contact, skeleton as sk
from uniinter_jax.eval import metrics


def test_metrics_names_are_the_contact_module():
  assert metrics.hand_contact is contact.hand_contact
  assert metrics.hand_object_distance is contact.hand_object_distance
  assert metrics.CONTACT_THRESHOLD_WRIST == contact.CONTACT_THRESHOLD_WRIST == 0.10
  assert metrics.CONTACT_THRESHOLD_FINGER == contact.CONTACT_THRESHOLD_FINGER == 0.05


@pytest.mark.parametrize("module", ["uniinter_jax.contact", "uniinter_jax.data.official",
                                    "uniinter_jax.data.scene_file", "uniinter_jax.data.pipeline"])
def test_readers_do_not_import_eval(module):
  code = (f"import sys, {module}; bad = sorted(m for m in sys.modules if m.startswith('uniinter_jax.eval'));"
          "print(bad); sys.exit(1 if bad else 0)")
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
  assert out.returncode == 0, out.stdout + out.stderr


def test_hand_distance_and_contact_by_hand():
  joints = np.zeros((3, 22, 3))
  joints[:, sk.WRISTS[0]] = [0.0, 1.0, 0.0]
  joints[:, sk.WRISTS[1]] = [5.0, 1.0, 0.0]
  pts = np.zeros((3, 2, 3))
  pts[:, 0] = [[0.05, 1.0, 0.0], [0.0, 1.0, 0.12], [3.0, 0.0, 0.0]]
  pts[:, 1] = [[9.0, 9.0, 9.0]] * 3
  d = contact.hand_object_distance(joints, pts)
  np.testing.assert_allclose(d[:, 0], [0.05, 0.12, np.hypot(3.0, 1.0)], rtol=1e-12)
  np.testing.assert_array_equal(contact.hand_contact(joints, pts)[:, 0], [True, False, False])
  mask = np.array([[False, True]] * 3)
  assert not contact.hand_contact(joints, pts, mask).any()
  with pytest.raises(ValueError, match=r"object_points: expected shape \(3, N >= 1, 3\), got \(2, 2, 3\)"):
    contact.hand_object_distance(joints, pts[:2])
