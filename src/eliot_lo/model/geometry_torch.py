"""Torch twins of the numpy dual-quaternion / SE(3) functions in :mod:`eliot_lo.core.geometry`.

Same conventions (Hamilton quaternions ``(w, x, y, z)``; unit dual quaternions
``(qr, qd)`` with ``qd = 0.5 * (0, t) * qr``; canonical ``qr_w >= 0``), same formulas, but
differentiable and on any device / dtype, for the network head, the losses and training.
Every function accepts leading batch dimensions and is tested equal to its numpy twin.

Without autograd on the CPU (inference), the conversions between rotations, quaternions and
dual quaternions (:func:`quat_to_matrix`, :func:`matrix_to_quat`,
:func:`quat_translation_to_dual_quat`, :func:`matrix_to_dual_quat`,
:func:`dual_quat_to_matrix`) call their numpy twin: a pose head converts a handful of
poses, and their dozens of torch operations on tensors of a few numbers each cost 10-20x
the numpy twin's time (the same values up to float64 rounding).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from eliot_lo.core import geometry as np_geometry

__all__ = [
    "make_se3",
    "quat_multiply",
    "quat_conjugate",
    "quat_normalize",
    "quat_to_matrix",
    "matrix_to_quat",
    "dual_quat_multiply",
    "dual_quat_conjugate",
    "dual_quat_canonical",
    "dual_quat_normalize",
    "matrix_to_dual_quat",
    "dual_quat_translation",
    "dual_quat_to_matrix",
]

_EPS = 1e-12


def on_numpy_twin(*xs: Tensor) -> bool:
    """Whether a computation on ``xs`` runs on its numpy twin: no autograd, all on the CPU
    (these conversions, and the pose fits of :mod:`eliot_lo.model.flow`)."""
    return not torch.is_grad_enabled() and all(x.device.type == "cpu" for x in xs)


def to_numpy64(x: Tensor) -> np.ndarray:
    """``x`` as a float64 numpy array, for a numpy twin."""
    return x.detach().to(torch.float64).numpy()


def _from_numpy(a: np.ndarray, like: Tensor) -> Tensor:
    return torch.from_numpy(np.ascontiguousarray(a)).to(like.dtype)


def make_se3(R: Tensor, t: Tensor) -> Tensor:
    """``(..., 4, 4)`` transforms from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    # numpy's broadcast rule on the shapes: torch.broadcast_shapes imports torch.fx and sympy
    # on its first call (~0.5 s, a stall of a streaming frame)
    batch = tuple(np.broadcast_shapes(tuple(R.shape[:-2]), tuple(t.shape[:-1])))
    T = torch.zeros(batch + (4, 4), dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def quat_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product of ``(w, x, y, z)`` quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_conjugate(q: Tensor) -> Tensor:
    """``(w, -x, -y, -z)``."""
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def quat_normalize(q: Tensor) -> Tensor:
    """Unit quaternion with ``w >= 0`` (the norm is clamped away from zero)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    return torch.where(q[..., :1] < 0.0, -q, q)


def quat_to_matrix(q: Tensor) -> Tensor:
    """Quaternions -> rotation matrices ``(..., 3, 3)`` (normalises first)."""
    if on_numpy_twin(q):
        return _from_numpy(np_geometry.quat_to_matrix(to_numpy64(q)), q)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: Tensor) -> Tensor:
    """Rotation matrices (``3x3`` or the block of ``4x4``) -> unit quaternions, ``w >= 0``.

    Shepperd's method as in the numpy core (:func:`eliot_lo.core.geometry.matrix_to_quat`,
    the same table): the largest of ``|w|, |x|, |y|, |z|`` is recovered from the diagonal
    first, so every angle (including 180 degrees) is accurate.
    """
    R = R[..., :3, :3]
    if on_numpy_twin(R):
        return _from_numpy(np_geometry.matrix_to_quat(to_numpy64(R)), R)
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = (row.unbind(-1) for row in R.unbind(-2))
    a, b, c = m21 - m12, m02 - m20, m10 - m01
    d, e, f = m01 + m10, m02 + m20, m12 + m21
    K = torch.stack([
        1 + m00 + m11 + m22, a, b, c,
        a, 1 + m00 - m11 - m22, d, e,
        b, d, 1 - m00 + m11 - m22, f,
        c, e, f, 1 - m00 - m11 + m22,
    ], dim=-1).reshape(R.shape[:-2] + (4, 4))  # fmt: skip
    best = K.diagonal(dim1=-2, dim2=-1).argmax(dim=-1)  # the row 4 c q of the largest |c|
    q = K.gather(-2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    return quat_normalize(q)


def dual_quat_multiply(a: Tensor, b: Tensor) -> Tensor:
    """``(ar + eps ad)(br + eps bd) = ar br + eps (ar bd + ad br)``."""
    ar, ad = a[..., :4], a[..., 4:]
    br, bd = b[..., :4], b[..., 4:]
    return torch.cat([quat_multiply(ar, br), quat_multiply(ar, bd) + quat_multiply(ad, br)], -1)


def dual_quat_conjugate(dq: Tensor) -> Tensor:
    """Quaternion conjugate of both parts (the inverse motion of a unit dual quaternion)."""
    return torch.cat([quat_conjugate(dq[..., :4]), quat_conjugate(dq[..., 4:])], dim=-1)


def dual_quat_canonical(dq: Tensor) -> Tensor:
    """Pick the sign of ``q`` / ``-q`` so that the real part has ``w >= 0``."""
    return torch.where(dq[..., :1] < 0.0, -dq, dq)


def dual_quat_normalize(dq: Tensor, eps: float = 1e-6) -> Tensor:
    """Project onto unit dual quaternions: ``|qr| = 1``, ``qr . qd = 0``, ``qr_w >= 0``.

    Both parts are divided by ``|qr|``, then the component of ``qd`` along ``qr`` is
    removed, exactly as :func:`eliot_lo.core.geometry.dual_quat_normalize`, including its
    guard: a real part with ``|qr| < eps`` (no rotation to normalise; dividing would scale
    ``qd`` by ``1 / |qr|``) becomes the identity ``qr = (1, 0, 0, 0), qd = 0``. The division
    uses a safe denominator inside ``torch.where``, so the gradient stays finite (it is
    zero for the guarded rows, whose output is constant).
    """
    qr_raw, qd_raw = dq[..., :4], dq[..., 4:]
    n2 = (qr_raw * qr_raw).sum(dim=-1, keepdim=True)
    small = n2 < eps * eps
    n = torch.where(small, torch.ones_like(n2), n2).sqrt()
    identity = torch.zeros_like(qr_raw)
    identity[..., 0] = 1.0
    qr = torch.where(small, identity, qr_raw / n)
    qd = torch.where(small, torch.zeros_like(qd_raw), qd_raw / n)
    qd = qd - (qr * qd).sum(dim=-1, keepdim=True) * qr
    return dual_quat_canonical(torch.cat([qr, qd], dim=-1))


def matrix_to_dual_quat(T: Tensor) -> Tensor:
    """Rigid transforms ``(..., 4, 4)`` -> canonical unit dual quaternions ``(..., 8)``."""
    if on_numpy_twin(T):
        return _from_numpy(np_geometry.matrix_to_dual_quat(to_numpy64(T)), T)
    return quat_translation_to_dual_quat(matrix_to_quat(T[..., :3, :3]), T[..., :3, 3])


def quat_translation_to_dual_quat(qr: Tensor, t: Tensor) -> Tensor:
    """A unit rotation quaternion ``(..., 4)`` (``w >= 0``) and a translation ``(..., 3)``
    -> the dual quaternion ``(..., 8)`` of "rotate, then translate"."""
    if on_numpy_twin(qr, t):
        return _from_numpy(np_geometry.quat_translation_to_dual_quat(to_numpy64(qr), to_numpy64(t)), qr)
    tq = torch.cat([torch.zeros_like(t[..., :1]), t], dim=-1)
    return torch.cat([qr, 0.5 * quat_multiply(tq, qr)], dim=-1)


def dual_quat_translation(dq: Tensor) -> Tensor:
    """Translation ``t = 2 qd qr*`` (vector part) of unit dual quaternions."""
    return 2.0 * quat_multiply(dq[..., 4:], quat_conjugate(dq[..., :4]))[..., 1:]


def dual_quat_to_matrix(dq: Tensor) -> Tensor:
    """Dual quaternions ``(..., 8)`` -> rigid transforms ``(..., 4, 4)``; normalises first."""
    if on_numpy_twin(dq):
        return _from_numpy(np_geometry.dual_quat_to_matrix(to_numpy64(dq)), dq)
    dq = dual_quat_normalize(dq)
    return make_se3(quat_to_matrix(dq[..., :4]), dual_quat_translation(dq))
