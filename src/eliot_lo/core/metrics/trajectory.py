"""ATE and RPE (numpy only).

:func:`ate_rmse` is the RMSE of position differences after an optional Umeyama alignment
(Umeyama, "Least-squares estimation of transformation parameters between two point
patterns", TPAMI 1991): SE(3) (rotation + translation) or Sim(3) (+ scale). :func:`rpe` is
evo's relative pose error ``E_i = inv(inv(Q_i) Q_{i+d}) inv(P_i) P_{i+d}`` (Q reference,
P estimate) over frame pairs ``d`` apart, translation in m and rotation angle in degrees
(Sturm et al., IROS 2012; Grupp, evo ``metrics.RPE`` with ``translation_part`` and
``rotation_angle_deg``), computed exactly as evo does:

* every inverse is evo's ``lie.se3_inverse``, ``[R^T | -R^T t]`` (not a general inverse);
* the angle is evo's ``lie.so3_log_angle``: scipy's ``Rotation.from_matrix`` first projects
  a rotation block that is not orthonormal (poses read from text files never quite are)
  onto the nearest rotation (SVD, ``U V^T``), then the angle is that of its quaternion.
  Here: :func:`~eliot_lo.core.geometry.orthonormalize`, then
  ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)`` (the same angle, accurate for the tiny
  frame-to-frame errors where ``acos`` of the trace loses half the digits).

Without the projection, the devkit's ``acos((tr E - 1) / 2)`` on a 300-frame run read 5.5 %
more rotation error than evo (0.017747 vs 0.016828 deg). ``tests/test_metrics.py`` checks
the RPE against evo's formula (scipy) on perturbed KITTI ground truth.

The public functions validate their poses (:mod:`.poses`); ``_ate_rmse`` and ``_rpe`` take
validated arrays (:func:`~eliot_lo.core.metrics.kitti_evaluate` validates once per sequence).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eliot_lo.core.geometry import orthonormalize
from eliot_lo.core.metrics.poses import validate_pose_pair
from eliot_lo.core.metrics.units import Unit, finite_or_none
from eliot_lo.errors import EliotError

__all__ = ["RpeResult", "umeyama_alignment", "align_trajectory", "ate_rmse", "rpe", "so3_log_angle"]


def umeyama_alignment(
    source: np.ndarray, target: np.ndarray, *, with_scale: bool = False
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``(R, t, s)`` with ``target ~ s R source + t`` (Umeyama 1991, eqs. 38-42).

    ``source``/``target``: ``(N, 3)``. ``s = 1`` unless ``with_scale``. Needs ``N >= 3``
    non-collinear points for a unique rotation (degenerate input still returns a proper
    rotation via the sign correction ``S``).
    """
    X = np.asarray(source, dtype=np.float64)
    Y = np.asarray(target, dtype=np.float64)
    if X.shape != Y.shape or X.ndim != 2 or X.shape[1] != 3:
        raise EliotError(f"alignment needs two (N, 3) point sets, got {X.shape} and {Y.shape}")
    if len(X) < 2:
        raise EliotError("alignment needs at least 2 poses")
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mx, Y - my
    sigma_x = np.mean(np.sum(Xc * Xc, axis=1))
    cov = Yc.T @ Xc / len(X)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    Rm = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / sigma_x) if with_scale and sigma_x > 0 else 1.0
    t = my - s * Rm @ mx
    return Rm, t, s


_ALIGN_MODES = {None: None, "none": None, "se3": False, "sim3": True}


def _with_scale(align: str | None) -> bool | None:
    """``align`` -> ``None`` (no alignment), ``False`` (SE(3)) or ``True`` (Sim(3))."""
    if align not in _ALIGN_MODES:
        raise EliotError(f"unknown alignment {align!r}; use none, se3 or sim3")
    return _ALIGN_MODES[align]


def align_trajectory(gt: np.ndarray, est: np.ndarray, align: str | None) -> np.ndarray:
    """``est`` aligned onto ``gt`` by positions: ``None`` (as is), ``"se3"`` or ``"sim3"``.

    The similarity ``(s, R, t)`` is applied as ``p -> s R p + t`` to positions and ``R`` to
    orientations.
    """
    with_scale = _with_scale(align)
    G, P = validate_pose_pair(gt, est)
    return _aligned(G, P, with_scale)


def _aligned(G: np.ndarray, P: np.ndarray, with_scale: bool | None) -> np.ndarray:
    """A copy of validated ``P`` aligned onto validated ``G`` (see :func:`align_trajectory`)."""
    P = P.copy()
    if with_scale is None:
        return P
    Rm, t, s = umeyama_alignment(P[:, :3, 3], G[:, :3, 3], with_scale=with_scale)
    P[:, :3, :3] = Rm @ P[:, :3, :3]
    P[:, :3, 3] = s * P[:, :3, 3] @ Rm.T + t
    return P


def ate_rmse(gt: np.ndarray, est: np.ndarray, align: str | None = None) -> float:
    """Absolute trajectory error: RMSE of position differences (m) after optional alignment."""
    G, P = validate_pose_pair(gt, est)
    return _ate_rmse(G, P, align)


def _ate_rmse(G: np.ndarray, P: np.ndarray, align: str | None) -> float:
    """:func:`ate_rmse` of validated poses."""
    if len(G) == 0:
        return float("nan")
    P = _aligned(G, P, _with_scale(align))
    diff = G[:, :3, 3] - P[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum(diff * diff, axis=1))))


@dataclass(frozen=True)
class RpeResult:
    """Relative pose errors over frame pairs ``delta`` apart: ``trans`` (m), ``rot`` (deg)."""

    trans: np.ndarray
    rot: np.ndarray
    delta: int

    @property
    def trans_rmse(self) -> float:
        return float(np.sqrt(np.mean(self.trans**2))) if len(self.trans) else float("nan")

    @property
    def rot_rmse(self) -> float:
        return float(np.sqrt(np.mean(self.rot**2))) if len(self.rot) else float("nan")

    @property
    def trans_mean(self) -> float:
        return float(np.mean(self.trans)) if len(self.trans) else float("nan")

    @property
    def rot_mean(self) -> float:
        return float(np.mean(self.rot)) if len(self.rot) else float("nan")

    def to_dict(self) -> dict:
        return {
            "delta": self.delta,
            "trans_rmse": finite_or_none(self.trans_rmse),
            "rot_rmse": finite_or_none(self.rot_rmse),
            "trans_mean": finite_or_none(self.trans_mean),
            "rot_mean": finite_or_none(self.rot_mean),
            "units": {"trans": Unit.meters.value, "rot": Unit.degrees.value},
        }


def _se3_inverse(T: np.ndarray) -> np.ndarray:
    """evo's ``lie.se3_inverse``: ``[R^T | -R^T t]`` of ``(..., 4, 4)`` poses."""
    R_inv = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros(T.shape)
    out[..., :3, :3] = R_inv
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R_inv, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def so3_log_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of the nearest rotation to ``R`` ``(..., 3, 3)``: evo's
    ``lie.so3_log_angle`` (scipy ``Rotation.from_matrix(R).magnitude()``)."""
    Rn = orthonormalize(np.asarray(R, dtype=np.float64)[..., :3, :3])
    axis = np.stack([Rn[..., 2, 1] - Rn[..., 1, 2], Rn[..., 0, 2] - Rn[..., 2, 0], Rn[..., 1, 0] - Rn[..., 0, 1]], -1)
    cos = 0.5 * (Rn[..., 0, 0] + Rn[..., 1, 1] + Rn[..., 2, 2] - 1.0)
    return np.arctan2(0.5 * np.linalg.norm(axis, axis=-1), cos)


def rpe(gt: np.ndarray, est: np.ndarray, delta: int = 1) -> RpeResult:
    """Frame-to-frame (``delta`` = 1) relative pose error, exactly evo's (see module doc)."""
    G, P = validate_pose_pair(gt, est)
    return _rpe(G, P, delta)


def _rpe(G: np.ndarray, P: np.ndarray, delta: int) -> RpeResult:
    """:func:`rpe` of validated poses."""
    if delta < 1:
        raise EliotError(f"RPE delta must be >= 1, got {delta}")
    if len(G) <= delta:
        return RpeResult(np.zeros(0), np.zeros(0), delta)
    Q_rel = _se3_inverse(G[:-delta]) @ G[delta:]
    P_rel = _se3_inverse(P[:-delta]) @ P[delta:]
    E = _se3_inverse(Q_rel) @ P_rel
    return RpeResult(np.linalg.norm(E[:, :3, 3], axis=1), np.degrees(so3_log_angle(E)), delta)
