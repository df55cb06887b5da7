"""Fixtures of the body tests: a small synthetic SMPL-format model written to disk."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
import scipy.sparse

from body_helpers import make_model_dict


@pytest.fixture
def model_dict() -> dict[str, np.ndarray]:
  return make_model_dict()


@pytest.fixture
def npz_path(tmp_path, model_dict):
  path = tmp_path / "SMPL_TEST.npz"
  np.savez(path, **model_dict)
  return path


@pytest.fixture
def pkl_path(tmp_path, model_dict):
  d = dict(model_dict)
  d["J_regressor"] = scipy.sparse.csc_matrix(d["J_regressor"])
  kt = d["kintree_table"].copy()
  kt[0, 0] = 4294967295  # the official files' root parent
  d["kintree_table"] = kt
  del d["weights"]
  d["lbs_weights"] = model_dict["weights"]  # the alias
  path = tmp_path / "SMPL_TEST.pkl"
  with open(path, "wb") as fh:
    pickle.dump(d, fh, protocol=2)
  return path
