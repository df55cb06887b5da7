from __future__ import annotations

import numpy as np
import pytest

from uniinter_jax.text import HashTextEncoder, TextFeatureCache


def test_hash_encoder_is_deterministic_and_semantic():
  enc = HashTextEncoder(64)
  a = enc.encode(["a person picks up the box", "A person picks up the BOX!", "two people shake hands"])
  assert a.shape == (3, 64) and a.dtype == np.float32
  np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 1.0, rtol=1e-5)
  np.testing.assert_array_equal(a[0], a[1])  # case and punctuation do not matter
  again = HashTextEncoder(64).encode(["a person picks up the box"])
  np.testing.assert_array_equal(again[0], a[0])  # same on every run
  b = enc.encode(["a person puts down the box"])[0]
  assert a[0] @ b > a[0] @ a[2] + 0.2  # shared words -> closer features
  assert np.all(enc.encode([""]) == 0)
  with pytest.raises(ValueError, match="captions"):
    enc.encode("a single string")
  with pytest.raises(ValueError, match="dim"):
    HashTextEncoder(0)


def test_cache_round_trip_and_refuses_another_encoder(tmp_path):
  path = tmp_path / "text.npz"
  cache = TextFeatureCache(HashTextEncoder(32), path)
  f = cache.get(["walk", "sit down", "walk"])
  assert f.shape == (3, 32) and len(cache) == 2
  cache.save()
  loaded = TextFeatureCache(HashTextEncoder(32), path)
  assert len(loaded) == 2
  np.testing.assert_array_equal(loaded.get(["sit down"])[0], f[1])
  with pytest.raises(ValueError, match="encoder"):
    TextFeatureCache(HashTextEncoder(16), path)
  (tmp_path / "bad.npz").write_bytes(b"not an npz")
  with pytest.raises(ValueError, match="bad.npz"):
    TextFeatureCache(HashTextEncoder(32), tmp_path / "bad.npz")
