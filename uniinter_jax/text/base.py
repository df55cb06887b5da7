"""The text-encoder interface, the built-in hashing encoder and the feature cache."""
from __future__ import annotations

import abc
import hashlib
import os
import re
from typing import Sequence

import numpy as np

_TOKEN = re.compile(r"[a-z0-9']+")


class TextEncoder(abc.ABC):
  """Maps captions to fixed-width features.

  Attributes:
    name: identifies the encoder and its weights (stored with caches and
      checkpoints, which refuse features of another encoder).
    dim: feature width D.
  """
  name: str
  dim: int

  @abc.abstractmethod
  def encode(self, captions: Sequence[str]) -> np.ndarray:
    """captions (B strings) -> f32[B, D]."""


class HashTextEncoder(TextEncoder):
  """A deterministic bag-of-words encoder that needs no weights.

  Each lower-cased word (and each pair of neighbouring words) maps to a fixed
  pseudo-random Gaussian vector seeded by its BLAKE2 hash; a caption's feature
  is the normalised sum, scaled to unit L2 norm. Captions that share words get
  correlated features, identical captions identical ones, on every machine.
  """

  def __init__(self, dim: int = 512, *, bigrams: bool = True):
    if int(dim) < 1:
      raise ValueError(f"dim: expected >= 1, got {dim}")
    self.dim = int(dim)
    self.bigrams = bool(bigrams)
    self.name = f"hash-bow-v1-d{self.dim}{'-bigram' if self.bigrams else ''}"

  def _vector(self, token: str) -> np.ndarray:
    seed = int.from_bytes(hashlib.blake2b(token.encode("utf-8"), digest_size=8).digest(), "little")
    return np.random.default_rng(seed).standard_normal(self.dim)

  def encode(self, captions: Sequence[str]) -> np.ndarray:
    if isinstance(captions, str):
      raise ValueError("captions: expected a sequence of strings, got a single string")
    out = np.zeros((len(captions), self.dim), np.float64)
    for i, caption in enumerate(captions):
      if not isinstance(caption, str):
        raise ValueError(f"captions[{i}]: expected a string, got {type(caption).__name__}")
      words = _TOKEN.findall(caption.lower())
      tokens = words + ([f"{a} {b}" for a, b in zip(words, words[1:])] if self.bigrams else [])
      v = sum((self._vector(t) for t in tokens), np.zeros(self.dim))
      n = np.linalg.norm(v)
      out[i] = v / n if n > 0 else v
    return out.astype(np.float32)


class TextFeatureCache:
  """caption -> feature for one encoder, optionally backed by an .npz file.

  The file stores the encoder's name and width; loading it with another
  encoder raises ValueError rather than mixing features.
  """

  def __init__(self, encoder: TextEncoder, path: str | os.PathLike | None = None):
    self.encoder = encoder
    self.path = None if path is None else os.fspath(path)
    self._features: dict[str, np.ndarray] = {}
    if self.path is not None and os.path.exists(self.path):
      self._load()

  def _load(self) -> None:
    try:
      with np.load(self.path, allow_pickle=False) as f:
        name, dim = str(f["encoder_name"]), int(f["dim"])
        captions, feats = list(f["captions"]), f["features"]
    except (KeyError, ValueError, OSError) as e:
      raise ValueError(f"{self.path}: expected a text-feature cache (.npz with encoder_name, dim, captions, "
                       f"features): {e}") from e
    if name != self.encoder.name or dim != self.encoder.dim:
      raise ValueError(f"{self.path}: features of encoder {name!r} (dim {dim}), but the encoder is "
                       f"{self.encoder.name!r} (dim {self.encoder.dim}); delete the file or use that encoder")
    if feats.shape != (len(captions), dim):
      raise ValueError(f"{self.path}: features: expected shape ({len(captions)}, {dim}), got {feats.shape}")
    self._features = {str(c): feats[i] for i, c in enumerate(captions)}

  def __len__(self) -> int:
    return len(self._features)

  def get(self, captions: Sequence[str]) -> np.ndarray:
    """f32[B, D] features, encoding (and remembering) captions not seen before."""
    missing = sorted({c for c in captions if c not in self._features})
    if missing:
      for c, f in zip(missing, self.encoder.encode(missing)):
        self._features[c] = f
    if not captions:
      return np.zeros((0, self.encoder.dim), np.float32)
    return np.stack([self._features[c] for c in captions]).astype(np.float32)

  def save(self, path: str | os.PathLike | None = None) -> str:
    path = os.fspath(path) if path is not None else self.path
    if path is None:
      raise ValueError("path: this cache has no file; pass one")
    captions = sorted(self._features)
    feats = (np.stack([self._features[c] for c in captions]) if captions
             else np.zeros((0, self.encoder.dim), np.float32))
    tmp = path + ".tmp.npz"
    np.savez(tmp, encoder_name=self.encoder.name, dim=self.encoder.dim, captions=np.array(captions, dtype=str),
             features=feats.astype(np.float32))
    os.replace(tmp, path)
    return path
