"""uniinter_jax: a JAX/Flax reimplementation of Uni-Inter.

Pure, jit/vmap/grad-composable building blocks:
  skeleton   SMPL 22-joint skeleton, bones, heading
  Grid       the UIV voxel grid and its coordinate maps (uniinter_jax.grid)
  uiv        voxelisation and composition of interacting entities
  heatmap    Gaussian joint distributions and expectation decoding
  losses     the paper's and the official code's training losses
"""
from uniinter_jax import grid, heatmap, losses, skeleton, uiv
from uniinter_jax.grid import Grid

__all__ = ["Grid", "grid", "heatmap", "losses", "skeleton", "uiv"]
__version__ = "0.1.0"
