"""SMPL / SMPL-X linear blend skinning in JAX (pure functions).

`load_model(path)` reads the official model files a user downloads (SMPL,
SMPL+H, SMPL-X; `.npz` or `.pkl`) into a `BodyModel` pytree;
`forward(model, betas, pose, transl)` is the standard LBS forward pass:

  v_shaped = v_template + shapedirs . [betas, expression]
  J        = J_regressor v_shaped                      (rest joints)
  v_posed  = v_shaped + posedirs . vec(R_j - I_3), j >= 1 (pose correctives)
  G_j      = G_parent(j) [R_j | J_j - J_parent(j)]     (kinematic chain)
  v        = sum_j w_vj (G_j - [0 | G_j J_j]) v_posed   (skinning) + transl

Units are the model's (metres for the official files); the model frame is the
model's (y up, facing +z for SMPL / SMPL-X, like `uniinter_jax.skeleton`).
One body per call; frames / batches come from `jax.vmap` (see
`forward_sequence`).
"""
from __future__ import annotations

import dataclasses
import os
import pickle
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax import _validate

_CONVERT_HELP = (
    "The file holds chumpy objects and chumpy is not installed (it does not install on "
    "recent Python/numpy). Convert the model to .npz once, in an environment that has "
    "chumpy (e.g. python 3.9, numpy<1.24, `pip install chumpy`), with "
    "`python -m uniinter_jax.body.smpl SRC.pkl DST.npz` (or `uniinter_jax.body.smpl."
    "convert_to_npz(src, dst)`), then load the .npz.")


@dataclasses.dataclass(frozen=True)
class BodyModel:
  """An SMPL-family body model: arrays are pytree leaves, sizes are static.

  Attributes:
    v_template: f32[V, 3] template vertices (model units, metres).
    shapedirs: f32[V, 3, S + E] shape blend shapes, then expression blend shapes.
    posedirs: f32[V, 3, 9 (J - 1)] pose-corrective blend shapes.
    J_regressor: f32[J, V] rest-joint regressor.
    weights: f32[V, J] skinning weights (rows sum to 1).
    faces: i32[F, 3] triangle vertex indices.
    parents: static tuple of J ints, -1 for the root; parents[j] < j.
    num_betas: static S, the number of shape components.
    num_expression: static E, the number of expression components (SMPL-X).
    kind: static "smpl", "smplh" or "smplx" (a guess from J; informative only).
  """
  v_template: jax.Array
  shapedirs: jax.Array
  posedirs: jax.Array
  J_regressor: jax.Array
  weights: jax.Array
  faces: jax.Array
  parents: tuple[int, ...] = dataclasses.field(metadata=dict(static=True), default=())
  num_betas: int = dataclasses.field(metadata=dict(static=True), default=0)
  num_expression: int = dataclasses.field(metadata=dict(static=True), default=0)
  kind: str = dataclasses.field(metadata=dict(static=True), default="smpl")

  @property
  def num_joints(self) -> int:
    return len(self.parents)

  @property
  def num_vertices(self) -> int:
    return int(self.v_template.shape[0])


jax.tree_util.register_dataclass(
    BodyModel,
    data_fields=["v_template", "shapedirs", "posedirs", "J_regressor", "weights", "faces"],
    meta_fields=["parents", "num_betas", "num_expression", "kind"])


# --------------------------------------------------------------------------- loading

_REQUIRED = ("v_template", "shapedirs", "posedirs", "J_regressor", "kintree_table")
_ALIASES = {"weights": ("weights", "lbs_weights"), "f": ("f", "faces")}


def _to_numpy(path: str, key: str, value: Any) -> np.ndarray:
  if hasattr(value, "toarray"):  # scipy.sparse
    value = value.toarray()
  elif hasattr(value, "r") and not isinstance(value, np.ndarray):  # chumpy (when installed)
    value = value.r
  try:
    return np.asarray(value)
  except Exception as e:  # pragma: no cover - exotic objects
    raise ValueError(f"{path}: key {key!r} is not an array ({type(value).__name__})") from e


class _NoChumpyUnpickler(pickle.Unpickler):

  def find_class(self, module, name):
    if module.split(".")[0] == "chumpy":
      raise _ChumpyError(module, name)
    return super().find_class(module, name)


class _ChumpyError(Exception):
  pass


def _read_raw(path: str) -> dict[str, Any]:
  ext = os.path.splitext(path)[1].lower()
  if ext == ".npz":
    with np.load(path, allow_pickle=False) as z:
      out = {}
      for k in z.files:
        try:
          out[k] = z[k]
        except ValueError:  # an object array (e.g. SMPL-X part tables) this reader does not need
          continue
      return out
  if ext == ".pkl":
    with open(path, "rb") as fh:
      try:
        data = _NoChumpyUnpickler(fh, encoding="latin1").load()
      except _ChumpyError:
        try:
          import chumpy  # noqa: F401  # pylint: disable=import-outside-toplevel,unused-import
        except ImportError:
          raise ValueError(f"path: {path}: {_CONVERT_HELP}") from None
        fh.seek(0)
        data = pickle.load(fh, encoding="latin1")
    if not isinstance(data, dict):
      raise ValueError(f"path: {path}: expected a pickled dict, got {type(data).__name__}")
    return data
  raise ValueError(f"path: expected a .npz or .pkl model file, got {path!r}")


def convert_to_npz(src: str, dst: str) -> None:
  """Converts an official model file (.pkl, possibly with chumpy arrays) to .npz.

  Needs chumpy only when `src` holds chumpy objects. Writes the keys
  `load_model` reads (dense float32 / int arrays).
  """
  raw = _read_raw(os.fspath(src))
  keep = set(_REQUIRED) | {a for al in _ALIASES.values() for a in al}
  out = {k: _to_numpy(src, k, v) for k, v in raw.items() if k in keep}
  np.savez(dst, **out)


def _get(path: str, raw: dict, key: str) -> np.ndarray:
  for k in _ALIASES.get(key, (key,)):
    if k in raw:
      return _to_numpy(path, k, raw[k])
  names = " or ".join(repr(k) for k in _ALIASES.get(key, (key,)))
  raise ValueError(f"path: {path}: missing key {names}")


def load_model(path: str | os.PathLike, *, num_betas: int | None = None,
               num_expression: int | None = None) -> BodyModel:
  """Reads an official SMPL / SMPL+H / SMPL-X model file.

  Accepted: `.npz` (e.g. SMPLX_NEUTRAL.npz, or converted SMPL files) and
  `.pkl` (SMPL / SMPL+H / SMPL-X; a scipy.sparse `J_regressor` is densified;
  files with chumpy arrays need chumpy or a one-time conversion to .npz, see
  `convert_to_npz`). Keys: v_template, shapedirs, posedirs, J_regressor,
  weights (or lbs_weights), kintree_table, f (or faces; optional).

  Args:
    path: the model file.
    num_betas: shape components S; default: all of `shapedirs` for SMPL /
      SMPL+H, and 300 (or 10 for the 20-component files) for SMPL-X, the rest
      being expression components.
    num_expression: expression components E (SMPL-X); default: the rest.
  Returns:
    BodyModel (float32 arrays).
  Raises:
    ValueError naming the path and the key for a missing key, a bad shape or
    an unreadable file.
  """
  path = os.fspath(path)
  if not os.path.exists(path):
    raise ValueError(f"path: no such model file {path!r}")
  raw = _read_raw(path)
  v_template = _get(path, raw, "v_template").astype(np.float32)
  shapedirs = _get(path, raw, "shapedirs").astype(np.float32)
  posedirs = _get(path, raw, "posedirs").astype(np.float32)
  J_regressor = _get(path, raw, "J_regressor").astype(np.float32)
  weights = _get(path, raw, "weights").astype(np.float32)
  kintree = _get(path, raw, "kintree_table").astype(np.int64)
  try:
    faces = _get(path, raw, "f").astype(np.int32)
  except ValueError:
    faces = np.zeros((0, 3), np.int32)

  if v_template.ndim != 2 or v_template.shape[1] != 3:
    raise ValueError(f"path: {path}: key 'v_template': expected shape [V, 3], got {v_template.shape}")
  V = v_template.shape[0]
  if kintree.ndim != 2 or kintree.shape[0] != 2:
    raise ValueError(f"path: {path}: key 'kintree_table': expected shape [2, J], got {kintree.shape}")
  J = kintree.shape[1]
  # kintree_table[0] holds parents in joint order (root: -1 or 2**32 - 1), row 1 the ids.
  ids = kintree[1]
  if not np.array_equal(ids, np.arange(J)):
    raise ValueError(f"path: {path}: key 'kintree_table': expected joint ids 0..{J - 1} in row 1")
  par = kintree[0].copy()
  par[0] = -1
  parents = tuple(int(p) for p in par)
  if any(not 0 <= p < j for j, p in enumerate(parents) if j > 0):
    raise ValueError(f"path: {path}: key 'kintree_table': every parent must precede its child, got {parents}")
  if shapedirs.ndim == 2:
    shapedirs = shapedirs.reshape(V, 3, -1)
  if shapedirs.ndim != 3 or shapedirs.shape[:2] != (V, 3):
    raise ValueError(f"path: {path}: key 'shapedirs': expected shape [{V}, 3, S], got {shapedirs.shape}")
  if posedirs.ndim == 2 and posedirs.shape == (9 * (J - 1), 3 * V):  # smplx-style [P, V*3]
    posedirs = posedirs.T.reshape(V, 3, -1)
  if posedirs.shape != (V, 3, 9 * (J - 1)):
    raise ValueError(f"path: {path}: key 'posedirs': expected shape [{V}, 3, {9 * (J - 1)}], got {posedirs.shape}")
  if J_regressor.shape != (J, V):
    raise ValueError(f"path: {path}: key 'J_regressor': expected shape [{J}, {V}], got {J_regressor.shape}")
  if weights.shape != (V, J):
    raise ValueError(f"path: {path}: key 'weights': expected shape [{V}, {J}], got {weights.shape}")
  if faces.size and (faces.ndim != 2 or faces.shape[1] != 3):
    raise ValueError(f"path: {path}: key 'f': expected shape [F, 3], got {faces.shape}")

  kind = {24: "smpl", 52: "smplh", 55: "smplx"}.get(J, "smpl")
  total = shapedirs.shape[2]
  # SMPL-X files hold 300 shape + 100 expression components (older ones 10 + 10).
  shape_total = (300 if total >= 400 else min(10, total)) if kind == "smplx" else total
  expr_total = total - shape_total
  num_betas = shape_total if num_betas is None else int(num_betas)
  num_expression = expr_total if num_expression is None else int(num_expression)
  if not 0 <= num_betas <= shape_total:
    raise ValueError(f"num_betas: expected 0..{shape_total} for {path}, got {num_betas}")
  if not 0 <= num_expression <= expr_total:
    raise ValueError(f"num_expression: expected 0..{expr_total} for {path}, got {num_expression}")
  shapedirs = np.concatenate([shapedirs[:, :, :num_betas],
                              shapedirs[:, :, shape_total:shape_total + num_expression]], axis=2)
  return BodyModel(v_template=jnp.asarray(v_template), shapedirs=jnp.asarray(shapedirs),
                   posedirs=jnp.asarray(posedirs), J_regressor=jnp.asarray(J_regressor),
                   weights=jnp.asarray(weights), faces=jnp.asarray(faces), parents=parents,
                   num_betas=int(num_betas), num_expression=int(num_expression), kind=kind)


# --------------------------------------------------------------------------- rotations

def rodrigues(rotvec: jax.Array) -> jax.Array:
  """Axis-angle f[..., 3] (radians) -> rotation matrices f[..., 3, 3].

  R = I_3 + a K + b K^2 with K = [r]_x, a = sin t / t, b = (1 - cos t) / t^2
  (t = |r|); below t = 1e-3 the Taylor series of a and b is used, so values and
  gradients are finite (and exact to float precision) at r = 0.
  """
  r = jnp.asarray(rotvec)
  t2 = jnp.sum(r * r, axis=-1)
  small = t2 < 1e-6
  t2s = jnp.where(small, 1.0, t2)
  t = jnp.sqrt(t2s)
  a = jnp.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, jnp.sin(t) / t)
  b = jnp.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - jnp.cos(t)) / t2s)
  x, y, z = r[..., 0], r[..., 1], r[..., 2]
  zero = jnp.zeros_like(x)
  K = jnp.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(r.shape[:-1] + (3, 3))
  eye = jnp.eye(3, dtype=r.dtype)
  return eye + a[..., None, None] * K + b[..., None, None] * _mm(K, K)


# --------------------------------------------------------------------------- forward pass

def _pad(name: str, x, n: int, dtype) -> jax.Array:
  x = jnp.asarray(x, dtype)
  if x.ndim != 1:
    raise ValueError(f"{name}: expected shape [<= {n}], got {x.shape}")
  if x.shape[0] > n:
    raise ValueError(f"{name}: expected at most {n} components, got shape {x.shape}")
  return jnp.pad(x, (0, n - x.shape[0]))


def _check_inputs(model: BodyModel, betas, pose, transl, expression):
  if not isinstance(model, BodyModel):
    raise ValueError(f"model: expected a BodyModel, got {type(model).__name__}")
  J = model.num_joints
  dtype = jnp.result_type(model.v_template.dtype, jnp.asarray(pose).dtype)
  if not jnp.issubdtype(dtype, jnp.floating):
    dtype = jnp.float32
  _validate.check_rank_tail("pose", pose, (None, 3), rank=2)
  if np.shape(pose)[0] > J:
    raise ValueError(f"pose: expected shape [<= {J}, 3] (axis-angle, global orient first), got {np.shape(pose)}")
  pose = jnp.asarray(pose, dtype)
  pose = jnp.pad(pose, ((0, J - pose.shape[0]), (0, 0)))
  betas = _pad("betas", jnp.zeros((0,)) if betas is None else betas, model.num_betas, dtype)
  expr = _pad("expression", jnp.zeros((0,)) if expression is None else expression, model.num_expression, dtype)
  if transl is None:
    transl = jnp.zeros((3,), dtype)
  _validate.check_rank_tail("transl", transl, (3,), rank=1)
  return jnp.concatenate([betas, expr]), pose, jnp.asarray(transl, dtype), dtype


def _rest(model: BodyModel, coeffs: jax.Array, dtype):
  v_shaped = model.v_template.astype(dtype) + jnp.einsum("vcs,s->vc", model.shapedirs.astype(dtype), coeffs)
  joints = model.J_regressor.astype(dtype) @ v_shaped
  return v_shaped, joints


def _mm(a: jax.Array, b: jax.Array) -> jax.Array:
  """Batched 3x3 products a @ b as broadcast multiply-adds (fuses well, compiles fast on CPU)."""
  return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def _levels(parents: tuple[int, ...]) -> list[np.ndarray]:
  depth = [0] * len(parents)
  for j in range(1, len(parents)):
    depth[j] = depth[parents[j]] + 1
  return [np.array([j for j in range(len(parents)) if depth[j] == d]) for d in range(max(depth) + 1)]


def _chain(parents: tuple[int, ...], rots: jax.Array, rest_joints: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Global rotations f[J, 3, 3] and posed joint positions f[J, 3] (no transl).

  Computed one tree level at a time (all joints of a depth in one batched op).
  """
  levels = _levels(parents)
  par = np.asarray(parents)
  order = np.concatenate(levels)  # joints by depth
  where = np.empty(len(parents), np.int64)
  where[order] = np.arange(len(parents))
  g_rot, g_pos = rots[levels[0]], rest_joints[levels[0]]
  for idx in levels[1:]:
    pr = g_rot[where[par[idx]]]
    pp = g_pos[where[par[idx]]]
    bone = rest_joints[idx] - rest_joints[par[idx]]
    g_rot = jnp.concatenate([g_rot, _mm(pr, rots[idx])])
    g_pos = jnp.concatenate([g_pos, pp + jnp.sum(pr * bone[:, None, :], axis=-1)])
  return g_rot[where], g_pos[where]


def forward_joints(model: BodyModel, betas: jax.Array | None, pose: jax.Array,
                   transl: jax.Array | None = None, expression: jax.Array | None = None) -> jax.Array:
  """Posed joints only (cheaper than `forward`; the pose correctives do not move joints).

  Args/Returns: as `forward`, returning joints f32[J, 3].
  """
  coeffs, pose, transl, _ = _check_inputs(model, betas, pose, transl, expression)
  return _joints_core(model, coeffs, pose, transl)


@jax.jit
def _joints_core(model: BodyModel, coeffs: jax.Array, pose: jax.Array, transl: jax.Array) -> jax.Array:
  _, rest_joints = _rest(model, coeffs, pose.dtype)
  _, joints = _chain(model.parents, rodrigues(pose), rest_joints)
  return joints + transl


def forward(model: BodyModel, betas: jax.Array | None, pose: jax.Array, transl: jax.Array | None = None,
            expression: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
  """SMPL / SMPL-X linear blend skinning of one body.

  Args:
    model: a BodyModel (J joints, V vertices, S shape and E expression comps).
    betas: f32[B_s] shape coefficients, B_s <= S (missing ones are 0); None = 0.
    pose: f32[K, 3] axis-angle per joint in radians, global orientation first,
      SMPL joint order, K <= J (missing joints, e.g. SMPL-X hands and jaw,
      are 0).
    transl: f32[3] global translation (model units), None = 0.
    expression: f32[B_e] SMPL-X expression coefficients, B_e <= E; None = 0.
  Returns:
    (vertices f32[V, 3], joints f32[J, 3]) in model units.
  Raises:
    ValueError naming the argument for a wrong shape.
  """
  coeffs, pose, transl, _ = _check_inputs(model, betas, pose, transl, expression)
  return _forward_core(model, coeffs, pose, transl)


@jax.jit
def _forward_core(model: BodyModel, coeffs: jax.Array, pose: jax.Array, transl: jax.Array
                  ) -> tuple[jax.Array, jax.Array]:
  dtype = pose.dtype
  v_shaped, rest_joints = _rest(model, coeffs, dtype)
  rots = rodrigues(pose)
  eye = jnp.eye(3, dtype=dtype)
  pose_feature = (rots[1:] - eye).reshape(-1)
  v_posed = v_shaped + jnp.einsum("vcp,p->vc", model.posedirs.astype(dtype), pose_feature)
  g_rot, g_pos = _chain(model.parents, rots, rest_joints)
  # Skinning transform of joint j: x -> G_rot (x - J_rest) + J_posed.
  g_trans = g_pos - jnp.sum(g_rot * rest_joints[:, None, :], axis=-1)
  w = model.weights.astype(dtype)
  v_rot = (w @ g_rot.reshape(-1, 9)).reshape(-1, 3, 3)
  v_trans = w @ g_trans
  vertices = jnp.sum(v_rot * v_posed[:, None, :], axis=-1) + v_trans
  return vertices + transl, g_pos + transl


def forward_sequence(model: BodyModel, betas: jax.Array | None, pose: jax.Array,
                     transl: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
  """`forward` vmapped over frames: betas f32[B_s] shared, pose f32[T, K, 3], transl f32[T, 3].

  Returns (vertices f32[T, V, 3], joints f32[T, J, 3]).
  """
  _validate.check_rank_tail("pose", pose, (None, 3), rank=3)
  T = np.shape(pose)[0]
  if transl is None:
    transl = jnp.zeros((T, 3), jnp.asarray(pose).dtype)
  _validate.check_rank_tail("transl", transl, (3,), rank=2)
  if np.shape(transl)[0] != T:
    raise ValueError(f"transl: expected shape [{T}, 3] (one per pose frame), got {np.shape(transl)}")
  return _forward_frames(model, betas, pose, transl)


_forward_frames = jax.jit(jax.vmap(forward, in_axes=(None, None, 0, 0)))


if __name__ == "__main__":  # python -m uniinter_jax.body.smpl SRC.pkl DST.npz
  import sys
  if len(sys.argv) != 3:
    raise SystemExit("usage: python -m uniinter_jax.body.smpl SRC.pkl DST.npz")
  convert_to_npz(sys.argv[1], sys.argv[2])
  print(f"wrote {sys.argv[2]}")
