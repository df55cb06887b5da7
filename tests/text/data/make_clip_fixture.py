"""Writes clip_tiny_parity.npz for tests/text/test_clip.py: a PyTorch reference
of the OpenAI CLIP text transformer (the architecture of openai/CLIP
model.py: ResidualAttentionBlock with nn.MultiheadAttention, QuickGELU,
causal mask, ln_final, EOT pooling, text_projection) with a tiny config and
seeded numpy weights (`tiny_state_dict`, numpy only, so the test can rebuild
them without torch), and its outputs; plus, when open_clip's tokenizer
imports (needs torch, ftfy, regex), its token ids for `TOKENIZER_TEXTS`.

Run with a Python that has torch (e.g. Debian's python3-torch):
  python3 tests/text/data/make_clip_fixture.py [OPEN_CLIP_TOKENIZER_PY]
"""
from __future__ import annotations

import os
import sys
from collections import OrderedDict

import numpy as np

TINY = dict(vocab_size=1000, context_length=16, width=64, layers=2, heads=4, embed_dim=32)
SEED = 0
TOKENIZER_TEXTS = [
    "a photo of a cat",
    "A person walks forward, then turns around and sits down.",
    "Hello, world! It's 3.14 o'clock &amp; naïve café-owners don't jump.",
    "",
]


def tiny_state_dict(seed: int = SEED, **cfg) -> dict[str, np.ndarray]:
  """Seeded random f32 CLIP text weights in the OpenAI state-dict layout (numpy only)."""
  c = {**TINY, **cfg}
  rng = np.random.default_rng(seed)
  w, v, n, e = c["width"], c["vocab_size"], c["context_length"], c["embed_dim"]
  r = lambda *s, scale=0.1: (scale * rng.standard_normal(s)).astype(np.float32)
  sd = {"token_embedding.weight": r(v, w, scale=0.5), "positional_embedding": r(n, w),
        "ln_final.weight": 1 + r(w), "ln_final.bias": r(w), "text_projection": r(w, e, scale=w ** -0.5)}
  for i in range(c["layers"]):
    p = f"transformer.resblocks.{i}."
    sd.update({p + "ln_1.weight": 1 + r(w), p + "ln_1.bias": r(w), p + "ln_2.weight": 1 + r(w),
               p + "ln_2.bias": r(w),
               p + "attn.in_proj_weight": r(3 * w, w, scale=w ** -0.5), p + "attn.in_proj_bias": r(3 * w),
               p + "attn.out_proj.weight": r(w, w, scale=w ** -0.5), p + "attn.out_proj.bias": r(w),
               p + "mlp.c_fc.weight": r(4 * w, w, scale=w ** -0.5), p + "mlp.c_fc.bias": r(4 * w),
               p + "mlp.c_proj.weight": r(w, 4 * w, scale=(4 * w) ** -0.5), p + "mlp.c_proj.bias": r(w)})
  return sd


def tiny_tokens(seed: int = SEED, **cfg) -> np.ndarray:
  """i64[4, C] token rows: SOT(=V-2) ids EOT(=V-1) 0-padded, EOT the largest id, lengths 2..C."""
  c = {**TINY, **cfg}
  v, n = c["vocab_size"], c["context_length"]
  rng = np.random.default_rng(seed + 1)
  out = np.zeros((4, n), np.int64)
  for i, length in enumerate([2, 5, n // 2 + 1, n]):
    out[i, 0], out[i, length - 1] = v - 2, v - 1
    out[i, 1: length - 1] = rng.integers(1, v - 2, length - 2)
  return out


def torch_reference(sd: dict[str, np.ndarray], tokens: np.ndarray, heads: int) -> np.ndarray:
  """The OpenAI CLIP text tower in PyTorch, loaded with sd: tokens i64[B, C] -> f32[B, E]."""
  import torch
  from torch import nn

  class LayerNorm(nn.LayerNorm):
    def forward(self, x):
      return super().forward(x.float()).type(x.dtype)

  class QuickGELU(nn.Module):
    def forward(self, x):
      return x * torch.sigmoid(1.702 * x)

  class ResidualAttentionBlock(nn.Module):
    def __init__(self, d_model, n_head, attn_mask):
      super().__init__()
      self.attn = nn.MultiheadAttention(d_model, n_head)
      self.ln_1 = LayerNorm(d_model)
      self.mlp = nn.Sequential(OrderedDict([("c_fc", nn.Linear(d_model, d_model * 4)), ("gelu", QuickGELU()),
                                            ("c_proj", nn.Linear(d_model * 4, d_model))]))
      self.ln_2 = LayerNorm(d_model)
      self.attn_mask = attn_mask

    def forward(self, x):
      y = self.ln_1(x)
      x = x + self.attn(y, y, y, need_weights=False, attn_mask=self.attn_mask)[0]
      return x + self.mlp(self.ln_2(x))

  class TextTower(nn.Module):
    def __init__(self, vocab_size, context_length, width, layers, heads, embed_dim):
      super().__init__()
      mask = torch.empty(context_length, context_length).fill_(float("-inf")).triu_(1)
      self.token_embedding = nn.Embedding(vocab_size, width)
      self.positional_embedding = nn.Parameter(torch.empty(context_length, width))
      self.transformer = nn.Module()
      self.transformer.resblocks = nn.Sequential(*[ResidualAttentionBlock(width, heads, mask) for _ in range(layers)])
      self.ln_final = LayerNorm(width)
      self.text_projection = nn.Parameter(torch.empty(width, embed_dim))

    def forward(self, text):  # CLIP.encode_text
      x = self.token_embedding(text) + self.positional_embedding
      x = self.transformer.resblocks(x.permute(1, 0, 2)).permute(1, 0, 2)
      x = self.ln_final(x)
      return x[torch.arange(x.shape[0]), text.argmax(dim=-1)] @ self.text_projection

  w = sd["ln_final.weight"].shape[0]
  layers = len({k.split(".")[2] for k in sd if k.startswith("transformer.resblocks.")})
  m = TextTower(sd["token_embedding.weight"].shape[0], sd["positional_embedding"].shape[0], w, layers, heads,
                sd["text_projection"].shape[1]).eval()
  m.load_state_dict({k: torch.from_numpy(v) for k, v in sd.items()}, strict=True)
  with torch.no_grad():
    return m(torch.from_numpy(tokens)).numpy()


def main(argv: list[str]) -> None:
  import torch
  sd, tokens = tiny_state_dict(), tiny_tokens()
  out = torch_reference(sd, tokens, TINY["heads"])
  extra = {}
  if argv:  # open_clip/tokenizer.py, loaded by path (open_clip's __init__ pulls in timm etc.)
    import importlib.util
    spec = importlib.util.spec_from_file_location("oc_tokenizer", argv[0])
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    tok = mod.SimpleTokenizer(os.path.join(os.path.dirname(argv[0]), "bpe_simple_vocab_16e6.txt.gz"))
    extra = dict(tokenizer_texts=np.array(TOKENIZER_TEXTS), tokenizer_ids=tok(TOKENIZER_TEXTS).numpy().astype(np.int32))
  path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "clip_tiny_parity.npz")
  np.savez_compressed(path, tokens=tokens, outputs=out.astype(np.float32), heads=TINY["heads"], seed=SEED,
                      weights_checksum=np.float64(sum(float(np.abs(v).astype(np.float64).sum()) for v in sd.values())),
                      torch_version=np.array(torch.__version__), **extra)
  print(path, out.shape, list(extra))


if __name__ == "__main__":
  main(sys.argv[1:])
