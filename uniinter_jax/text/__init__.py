"""Text encoders: the `TextEncoder` interface, a built-in deterministic encoder
and a caption -> feature cache file.

Real encoders (CLIP ViT-B/32, MiniLM) come with the bodies-and-text issue; the
built-in `HashTextEncoder` needs no weights: it is the no-dependency fallback
and the default on the synthetic benchmark.
"""
from uniinter_jax.text.base import HashTextEncoder, TextEncoder, TextFeatureCache

__all__ = ["HashTextEncoder", "TextEncoder", "TextFeatureCache"]
