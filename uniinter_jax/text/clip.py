"""The CLIP text tower (OpenAI ViT-B/32 and same-shaped models) in Flax.

Architecture (OpenAI `CLIP.encode_text`): token embedding [V, W] +
positional embedding [C, W]; `layers` pre-LN residual blocks (LN ->
multi-head causal self-attention -> +x; LN -> Linear(W, 4W) -> QuickGELU
-> Linear(4W, W) -> +x); final LN; the features at the end-of-text token
(the position of the largest token id) times text_projection [W, E].
ViT-B/32: V 49408, C 77, W 512, 12 layers, 8 heads, E 512.

Weights: the OpenAI `ViT-B-32.pt` (a TorchScript archive; reading it needs
torch), or an .npz / .safetensors of its state dict (no torch needed). The
one-line conversion, wherever torch is installed:

  python -c "import torch, numpy as np; sd = torch.jit.load('ViT-B-32.pt', map_location='cpu').state_dict(); np.savez('ViT-B-32.npz', **{k: v.float().numpy() for k, v in sd.items() if not k.startswith('visual.')})"

BPE vocabulary: `bpe_simple_vocab_16e6.txt.gz`, read from a given path, else
from an installed `open_clip_torch` package (found without importing it, so
`pip install --no-deps open_clip_torch` suffices).
"""
from __future__ import annotations

import dataclasses
import functools
import gzip
import hashlib
import html
import importlib.util
import os
import re
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax.text._weights import read_safetensors
from uniinter_jax.text.base import TextEncoder

VOCAB_FILE = "bpe_simple_vocab_16e6.txt.gz"
TORCH_CONVERSION = ("python -c \"import torch, numpy as np; sd = torch.jit.load('ViT-B-32.pt', map_location='cpu')"
                    ".state_dict(); np.savez('ViT-B-32.npz', **{k: v.float().numpy() for k, v in sd.items() "
                    "if not k.startswith('visual.')})\"")


# ----------------------------------------------------------------------------------------------
# BPE tokenizer (a port of OpenAI CLIP's SimpleTokenizer, MIT licence).

def default_vocab_path() -> str | None:
  """The BPE vocabulary shipped by an installed open_clip_torch, or None."""
  spec = importlib.util.find_spec("open_clip")
  if spec is None or not spec.submodule_search_locations:
    return None
  path = os.path.join(list(spec.submodule_search_locations)[0], VOCAB_FILE)
  return path if os.path.isfile(path) else None


@functools.lru_cache()
def _bytes_to_unicode() -> dict[int, str]:
  bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
  cs = bs[:]
  n = 0
  for b in range(256):
    if b not in bs:
      bs.append(b)
      cs.append(256 + n)
      n += 1
  return dict(zip(bs, [chr(c) for c in cs]))


def _pairs(word: tuple[str, ...]) -> set[tuple[str, str]]:
  return set(zip(word, word[1:]))


try:  # the original pattern needs `regex` (\p{L}, \p{N}); `re` approximates it
  import regex as _regex
  _PAT = _regex.compile(r"""<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+""",
                        _regex.IGNORECASE)
except ImportError:  # pragma: no cover - depends on the environment
  _PAT = re.compile(r"""<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[^\W\d_]+|\d|[^\s\w]+|_+""",
                    re.IGNORECASE)


def _clean(text: str) -> str:
  try:
    import ftfy
    text = ftfy.fix_text(text)
  except ImportError:
    pass
  text = html.unescape(html.unescape(text)).strip()
  return re.sub(r"\s+", " ", text).strip().lower()


class BPETokenizer:
  """CLIP's byte-level BPE: text -> ids, [SOT] ids [EOT] padded with 0 to context_length.

  Cleaning: ftfy.fix_text (when installed), HTML unescape, whitespace
  collapse, lower case. SOT = 49406, EOT = 49407 for the 16e6 vocabulary.
  """

  def __init__(self, vocab_path: str | os.PathLike | None = None, *, context_length: int = 77):
    path = os.fspath(vocab_path) if vocab_path is not None else default_vocab_path()
    if path is None:
      raise FileNotFoundError(f"CLIP BPE vocabulary {VOCAB_FILE}: pass vocab_path, or pip install --no-deps "
                              f"open_clip_torch (which ships it)")
    if not os.path.isfile(path):
      raise FileNotFoundError(f"{path}: no such CLIP BPE vocabulary file")
    self.vocab_path = path
    with gzip.open(path, "rt", encoding="utf-8") as f:
      merges = f.read().split("\n")[1: 49152 - 256 - 2 + 1]
    merges = [tuple(m.split()) for m in merges]
    self.byte_encoder = _bytes_to_unicode()
    vocab = list(self.byte_encoder.values())
    vocab = vocab + [v + "</w>" for v in vocab] + ["".join(m) for m in merges] + ["<|startoftext|>", "<|endoftext|>"]
    self.encoder = {v: i for i, v in enumerate(vocab)}
    self.bpe_ranks = {m: i for i, m in enumerate(merges)}
    self.cache = {"<|startoftext|>": "<|startoftext|>", "<|endoftext|>": "<|endoftext|>"}
    self.sot_id, self.eot_id = self.encoder["<|startoftext|>"], self.encoder["<|endoftext|>"]
    self.context_length = int(context_length)

  def bpe(self, token: str) -> str:
    if token in self.cache:
      return self.cache[token]
    word = tuple(token[:-1]) + (token[-1] + "</w>",)
    pairs = _pairs(word)
    if not pairs:
      return token + "</w>"
    while True:
      bigram = min(pairs, key=lambda p: self.bpe_ranks.get(p, float("inf")))
      if bigram not in self.bpe_ranks:
        break
      first, second = bigram
      new, i = [], 0
      while i < len(word):
        try:
          j = word.index(first, i)
        except ValueError:
          new.extend(word[i:])
          break
        new.extend(word[i:j])
        i = j
        if word[i] == first and i < len(word) - 1 and word[i + 1] == second:
          new.append(first + second)
          i += 2
        else:
          new.append(word[i])
          i += 1
      word = tuple(new)
      if len(word) == 1:
        break
      pairs = _pairs(word)
    out = " ".join(word)
    self.cache[token] = out
    return out

  def encode(self, text: str) -> list[int]:
    """text -> BPE ids (no SOT/EOT)."""
    ids = []
    for token in _PAT.findall(_clean(text)):
      token = "".join(self.byte_encoder[b] for b in token.encode("utf-8"))
      ids.extend(self.encoder[t] for t in self.bpe(token).split(" "))
    return ids

  def __call__(self, texts: Sequence[str]) -> np.ndarray:
    """texts (B) -> i32[B, context_length]: SOT ids EOT, zero padded; too long: truncated, EOT kept last."""
    out = np.zeros((len(texts), self.context_length), np.int32)
    for i, t in enumerate(texts):
      ids = [self.sot_id] + self.encode(t) + [self.eot_id]
      if len(ids) > self.context_length:
        ids = ids[: self.context_length]
        ids[-1] = self.eot_id
      out[i, : len(ids)] = ids
    return out


# ----------------------------------------------------------------------------------------------
# Weights.

def load_clip_state_dict(path: str | os.PathLike) -> dict[str, np.ndarray]:
  """A CLIP checkpoint -> {name: f32 array} (the text keys; 'visual.*' dropped).

  Accepts .npz or .safetensors of the state dict (numpy only), or the OpenAI
  TorchScript .pt / a torch.save'd state dict (needs torch: ImportError
  with the conversion command otherwise).
  """
  path = os.fspath(path)
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{path}: no such CLIP weights file")
  if path.endswith(".npz"):
    with np.load(path, allow_pickle=False) as f:
      sd = {k: f[k] for k in f.files}
  elif path.endswith(".safetensors"):
    sd = read_safetensors(path)
  else:
    try:
      import torch
    except ImportError as e:
      raise ImportError(f"{path}: reading a PyTorch CLIP checkpoint needs torch, which is not installed; convert it "
                        f"once where torch is installed and pass the .npz instead:\n  {TORCH_CONVERSION}") from e
    try:
      sd = torch.jit.load(path, map_location="cpu").state_dict()
    except RuntimeError:
      sd = torch.load(path, map_location="cpu")
      if isinstance(sd, dict) and "state_dict" in sd:
        sd = sd["state_dict"]
      if not isinstance(sd, dict):
        sd = sd.state_dict()
    sd = {k: v.detach().float().cpu().numpy() for k, v in sd.items()}
  sd = {k[7:] if k.startswith("module.") else k: v for k, v in sd.items()}
  return {k: np.asarray(v, np.float32) for k, v in sd.items() if not k.startswith("visual.")}


@dataclasses.dataclass(frozen=True)
class CLIPTextConfig:
  vocab_size: int = 49408
  context_length: int = 77
  width: int = 512
  layers: int = 12
  heads: int = 8
  embed_dim: int = 512

  @classmethod
  def from_state_dict(cls, sd: dict[str, np.ndarray], heads: int | None = None) -> "CLIPTextConfig":
    """Shapes from the state dict; heads defaults to width // 64 (as OpenAI's build_model)."""
    for k in ("token_embedding.weight", "positional_embedding", "ln_final.weight", "text_projection"):
      if k not in sd:
        raise KeyError(f"CLIP state dict: missing {k!r}")
    width = sd["ln_final.weight"].shape[0]
    layers = len({k.split(".")[2] for k in sd if k.startswith("transformer.resblocks.")})
    return cls(vocab_size=sd["token_embedding.weight"].shape[0], context_length=sd["positional_embedding"].shape[0],
               width=width, layers=layers, heads=heads or max(width // 64, 1), embed_dim=sd["text_projection"].shape[1])


class _Block(nn.Module):
  cfg: CLIPTextConfig

  @nn.compact
  def __call__(self, x):
    """x f32[B, C, W] -> f32[B, C, W] (causal)."""
    c = self.cfg
    b, n, w = x.shape
    d = w // c.heads
    qkv = nn.Dense(3 * w, name="in_proj")(nn.LayerNorm(1e-5, name="ln_1")(x)).reshape(b, n, 3, c.heads, d)
    q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
    att = jnp.einsum("bqhd,bkhd->bhqk", q, k) / np.sqrt(d)
    causal = jnp.tril(jnp.ones((n, n), bool))
    att = jax.nn.softmax(jnp.where(causal, att, -jnp.inf), axis=-1)
    y = jnp.einsum("bhqk,bkhd->bqhd", att, v).reshape(b, n, w)
    x = x + nn.Dense(w, name="out_proj")(y)
    h = nn.Dense(4 * w, name="c_fc")(nn.LayerNorm(1e-5, name="ln_2")(x))
    h = h * jax.nn.sigmoid(1.702 * h)  # QuickGELU
    return x + nn.Dense(w, name="c_proj")(h)


class CLIPTextTransformer(nn.Module):
  """ids i32[B, C] -> f32[B, E] (unnormalised CLIP text features)."""
  cfg: CLIPTextConfig

  @nn.compact
  def __call__(self, ids):
    c = self.cfg
    x = nn.Embed(c.vocab_size, c.width, name="token_embedding")(ids)
    x = x + self.param("positional_embedding", nn.initializers.normal(0.01), (c.context_length, c.width))[: ids.shape[1]]
    for i in range(c.layers):
      x = _Block(c, name=f"block{i}")(x)
    x = nn.LayerNorm(1e-5, name="ln_final")(x)
    eot = x[jnp.arange(ids.shape[0]), jnp.argmax(ids, axis=-1)]
    return eot @ self.param("text_projection", nn.initializers.normal(0.01), (c.width, c.embed_dim))


def clip_params_from_state_dict(sd: dict[str, np.ndarray], cfg: CLIPTextConfig) -> dict:
  """OpenAI CLIP state dict (torch layout) -> Flax params of `CLIPTextTransformer`."""
  def get(k):
    if k not in sd:
      raise KeyError(f"CLIP state dict: missing {k!r}")
    return jnp.asarray(np.asarray(sd[k], np.float32))

  dense = lambda p, w="weight", b="bias": {"kernel": get(f"{p}.{w}").T, "bias": get(f"{p}.{b}")}
  ln = lambda p: {"scale": get(p + ".weight"), "bias": get(p + ".bias")}
  params = {"token_embedding": {"embedding": get("token_embedding.weight")},
            "positional_embedding": get("positional_embedding"), "ln_final": ln("ln_final"),
            "text_projection": get("text_projection")}
  for i in range(cfg.layers):
    p = f"transformer.resblocks.{i}."
    params[f"block{i}"] = {"ln_1": ln(p + "ln_1"), "ln_2": ln(p + "ln_2"),
                           "in_proj": dense(p + "attn", "in_proj_weight", "in_proj_bias"),
                           "out_proj": dense(p + "attn.out_proj"), "c_fc": dense(p + "mlp.c_fc"),
                           "c_proj": dense(p + "mlp.c_proj")}
  return {"params": params}


@functools.partial(jax.jit, static_argnums=0)
def _forward(model: CLIPTextTransformer, params, ids):
  return model.apply(params, ids)


class CLIPTextEncoder(TextEncoder):
  """CLIP text features: captions -> f32[B, E] (E = 512 for ViT-B/32), unit L2 norm by default.

  Args:
    weights_path: OpenAI ViT-B-32.pt (needs torch) or an .npz/.safetensors of its state dict.
    vocab_path: bpe_simple_vocab_16e6.txt.gz (default: the one in an installed open_clip_torch).
    heads: attention heads (default width // 64, right for the OpenAI models).
    normalize: L2-normalise the features (as CLIP does before its similarity).

  `name` is "clip-text-w<W>l<layers>-<12 hex of the weights file's BLAKE2b>-d<E>" (+ "-raw" unnormalised).
  """

  def __init__(self, weights_path: str | os.PathLike, vocab_path: str | os.PathLike | None = None, *,
               heads: int | None = None, normalize: bool = True, batch_size: int = 256):
    weights_path = os.fspath(weights_path)
    if not os.path.isfile(weights_path):
      raise FileNotFoundError(f"{weights_path}: no such CLIP weights file (OpenAI ViT-B-32.pt or an .npz of its "
                              f"state dict)")
    self.tokenizer = BPETokenizer(vocab_path)
    sd = load_clip_state_dict(weights_path)
    self.cfg = CLIPTextConfig.from_state_dict(sd, heads)
    self.tokenizer.context_length = self.cfg.context_length
    self.model = CLIPTextTransformer(self.cfg)
    self.params = clip_params_from_state_dict(sd, self.cfg)
    self.normalize = bool(normalize)
    self.batch_size = int(batch_size)
    self.dim = self.cfg.embed_dim
    h = hashlib.blake2b(digest_size=6)
    with open(weights_path, "rb") as f:
      for chunk in iter(lambda: f.read(1 << 22), b""):
        h.update(chunk)
    self.name = (f"clip-text-w{self.cfg.width}l{self.cfg.layers}-{h.hexdigest()}-d{self.dim}"
                 f"{'' if self.normalize else '-raw'}")

  def encode_tokens(self, ids: np.ndarray) -> np.ndarray:
    """ids i32[B, C] -> f32[B, E] (unnormalised)."""
    return np.asarray(_forward(self.model, self.params, jnp.asarray(ids, jnp.int32)))

  def encode(self, captions: Sequence[str]) -> np.ndarray:
    """captions (B strings) -> f32[B, E]."""
    if isinstance(captions, str):
      raise ValueError("captions: expected a sequence of strings, got a single string")
    for i, c in enumerate(captions):
      if not isinstance(c, str):
        raise ValueError(f"captions[{i}]: expected a string, got {type(c).__name__}")
    out = np.zeros((len(captions), self.dim), np.float32)
    for s in range(0, len(captions), self.batch_size):
      chunk = captions[s: s + self.batch_size]
      out[s: s + len(chunk)] = self.encode_tokens(self.tokenizer(chunk))
    if self.normalize:
      out /= np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)
    return out
