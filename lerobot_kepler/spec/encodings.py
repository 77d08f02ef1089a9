"""Value encodings of the paper's token representation (Section "Reading the encodings").

The one implementation of each encoding and its inverse; numpy arrays and torch tensors alike,
elementwise over leading dimensions.
"""

from __future__ import annotations

import numpy as np
import torch


def _lib(x):
    return torch if isinstance(x, torch.Tensor) else np


def _normalise(v, eps: float = 1e-12):
    if isinstance(v, torch.Tensor):
        return v / v.norm(dim=-1, keepdim=True).clamp_min(eps)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)


def _cat(parts):
    return torch.cat(parts, -1) if isinstance(parts[0], torch.Tensor) else np.concatenate(parts, -1)


def _dot(a, b):
    return (a * b).sum(-1)[..., None]


def angle_to_sincos(q):
    """Joint angle (rad) [...] -> (sin q, cos q) [..., 2]; removes the 2*pi wrap."""
    lib = _lib(q)
    return lib.stack([lib.sin(q), lib.cos(q)], -1)


def sincos_to_angle(sincos):
    """(sin q, cos q) [..., 2] -> q in (-pi, pi] via atan2."""
    return _lib(sincos).arctan2(sincos[..., 0], sincos[..., 1])


def symlog(x):
    """sign(x) * log(1 + |x|): near-identity around 0, compresses spikes."""
    lib = _lib(x)
    return lib.sign(x) * lib.log1p(lib.abs(x))


def symexp(y):
    """Inverse of symlog: sign(y) * (exp|y| - 1)."""
    lib = _lib(y)
    return lib.sign(y) * lib.expm1(lib.abs(y))


def quat_to_matrix(quat_wxyz):
    """Quaternion (w, x, y, z) [..., 4] -> rotation matrix [..., 3, 3]; normalises first, so q and -q agree."""
    lib = _lib(quat_wxyz)
    unit = _normalise(quat_wxyz)
    w, x, y, z = unit[..., 0], unit[..., 1], unit[..., 2], unit[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return lib.stack([lib.stack(row, -1) for row in rows], -2)


def quat_to_rot6d(quat_wxyz):
    """Quaternion (w, x, y, z) [..., 4] -> continuous 6-D rotation [..., 6] (Zhou et al. 2019):
    the first two columns of the rotation matrix, (r00, r10, r20, r01, r11, r21)."""
    mat = quat_to_matrix(quat_wxyz)
    return _cat([mat[..., :, 0], mat[..., :, 1]])


def rot6d_to_matrix(rot6d):
    """6-D rotation [..., 6] -> rotation matrix [..., 3, 3] by Gram-Schmidt (the inverse of quat_to_rot6d)."""
    lib = _lib(rot6d)
    b1 = _normalise(rot6d[..., 0:3])
    a2 = rot6d[..., 3:6]
    b2 = _normalise(a2 - _dot(b1, a2) * b1)
    b3 = np.cross(b1, b2) if lib is np else torch.linalg.cross(b1, b2, dim=-1)
    return lib.stack([b1, b2, b3], -1)
