from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest

from uniinter_jax.text import clip, get_encoder

DATA = os.path.join(os.path.dirname(__file__), "data")
_spec = importlib.util.spec_from_file_location("make_clip_fixture", os.path.join(DATA, "make_clip_fixture.py"))
mk = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mk)
HAVE_TORCH = importlib.util.find_spec("torch") is not None
needs_vocab = pytest.mark.skipif(clip.default_vocab_path() is None, reason="no CLIP BPE vocabulary "
                                 "(pip install --no-deps open_clip_torch ships bpe_simple_vocab_16e6.txt.gz)")


@pytest.fixture(scope="module")
def fixture():
  with np.load(os.path.join(DATA, "clip_tiny_parity.npz")) as f:
    return {k: f[k] for k in f.files}


def _flax(sd, heads, tokens):
  cfg = clip.CLIPTextConfig.from_state_dict(sd, heads)
  return np.asarray(clip.CLIPTextTransformer(cfg).apply(clip.clip_params_from_state_dict(sd, cfg),
                                                        np.asarray(tokens, np.int32)))


def test_parity_with_torch_fixture(fixture, tmp_path):
  """Outputs of the PyTorch reference (data/make_clip_fixture.py) on the same seeded weights."""
  sd = mk.tiny_state_dict(int(fixture["seed"]))
  assert sum(float(np.abs(v).astype(np.float64).sum()) for v in sd.values()) == float(fixture["weights_checksum"])
  np.testing.assert_array_equal(mk.tiny_tokens(int(fixture["seed"])), fixture["tokens"])
  np.savez(tmp_path / "tiny.npz", **sd)  # through the loader, as a user's converted file
  y = _flax(clip.load_clip_state_dict(tmp_path / "tiny.npz"), int(fixture["heads"]), fixture["tokens"])
  assert np.abs(y - fixture["outputs"]).max() < 1e-5 * max(1.0, np.abs(fixture["outputs"]).max())


@pytest.mark.skipif(not HAVE_TORCH, reason="torch not installed: the direct comparison runs where torch is; "
                    "test_parity_with_torch_fixture checks the committed torch outputs instead")
def test_parity_with_torch_direct():
  sd = mk.tiny_state_dict(3, width=32, layers=3, heads=2, context_length=12, vocab_size=300)
  tokens = mk.tiny_tokens(3, context_length=12, vocab_size=300)
  np.testing.assert_allclose(_flax(sd, 2, tokens), mk.torch_reference(sd, tokens, 2), atol=1e-5)


@needs_vocab
def test_tokenizer(fixture):
  t = clip.BPETokenizer()
  assert t.sot_id == 49406 and t.eot_id == 49407
  np.testing.assert_array_equal(t(["a photo of a cat"])[0, :7], [49406, 320, 1125, 539, 320, 2368, 49407])
  np.testing.assert_array_equal(t([str(s) for s in fixture["tokenizer_texts"]]), fixture["tokenizer_ids"])  # open_clip's
  long = t(["cat " * 200])[0]
  assert long.shape == (77,) and long[-1] == 49407 and long.argmax() == 76


@needs_vocab
def test_encoder_end_to_end(tmp_path):
  sd = mk.tiny_state_dict(1, vocab_size=49408, context_length=77, width=32, layers=1, heads=2, embed_dim=24)
  path = tmp_path / "clip_small.npz"
  np.savez(path, **sd)
  e = clip.CLIPTextEncoder(path, heads=2)
  caps = ["a man walks", "a dog", "a man walks"]
  x = e.encode(caps)
  assert x.shape == (3, 24) and e.dim == 24 and x.dtype == np.float32
  np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1, atol=1e-5)
  np.testing.assert_array_equal(x[0], x[2])
  raw = _flax(sd, 2, e.tokenizer(caps))
  np.testing.assert_allclose(x, raw / np.linalg.norm(raw, axis=1, keepdims=True), atol=1e-6)
  assert e.name.startswith("clip-text-w32l1-") and e.name.endswith("-d24")
  assert clip.CLIPTextEncoder(path, heads=2).name == e.name
  assert get_encoder("clip", weights_path=path).dim == 24


def test_errors(tmp_path):
  missing = tmp_path / "ViT-B-32.pt"
  with pytest.raises(FileNotFoundError, match=str(missing)):
    clip.CLIPTextEncoder(missing)
  with pytest.raises(FileNotFoundError, match=str(missing)):
    clip.load_clip_state_dict(missing)
  with pytest.raises(FileNotFoundError, match="nope.txt.gz"):
    clip.BPETokenizer(tmp_path / "nope.txt.gz")
  with pytest.raises(ValueError, match="weights_path"):
    get_encoder("clip")
  if not HAVE_TORCH:
    missing.write_bytes(b"PK\x03\x04 not really a torchscript archive")
    with pytest.raises(ImportError, match="np.savez"):
      clip.load_clip_state_dict(missing)
  np.savez(tmp_path / "bad.npz", x=np.zeros(3))
  with pytest.raises(KeyError, match="token_embedding"):
    clip.CLIPTextConfig.from_state_dict(clip.load_clip_state_dict(tmp_path / "bad.npz"))
