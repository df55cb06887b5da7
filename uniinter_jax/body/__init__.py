"""Bodies: SMPL / SMPL-X skinning, the capsule surrogate, fitting and BVH export.

See docs/body.md.
"""
from __future__ import annotations

from uniinter_jax.body.bvh import BVH, bvh_forward_kinematics, joints_to_bvh, read_bvh, solve_rotations
from uniinter_jax.body.fit import FitResult, fit_to_joints
from uniinter_jax.body.smpl import (BodyModel, convert_to_npz, forward, forward_joints, forward_sequence,
                                    load_model, rodrigues)
from uniinter_jax.body.surrogate import surrogate_points

__all__ = [
    "BVH", "BodyModel", "FitResult", "bvh_forward_kinematics", "convert_to_npz", "fit_to_joints", "forward",
    "forward_joints", "forward_sequence", "joints_to_bvh", "load_model", "read_bvh", "rodrigues",
    "solve_rotations", "surrogate_points",
]
