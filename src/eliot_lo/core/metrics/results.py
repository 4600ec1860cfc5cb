"""Several sequences: the per-sequence and pooled reports, :func:`kitti_evaluate` which
builds them (each pose array validated once per sequence) and :func:`merge_reports` which
pools reports already computed."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from eliot_lo.core.metrics.devkit import (
    KITTI_FRAME_PERIOD,
    KITTI_LENGTHS,
    KITTI_STEP_SIZE,
    SequenceErrors,
    _sequence_errors,
    empty_errors,
    pool_errors,
)
from eliot_lo.core.metrics.poses import validate_pose_pair
from eliot_lo.core.metrics.trajectory import RpeResult, _ate_rmse, _rpe
from eliot_lo.core.metrics.units import Unit, finite_or_none
from eliot_lo.errors import EliotError

__all__ = ["SequenceReport", "KittiReport", "kitti_evaluate", "merge_reports"]


@dataclass(frozen=True)
class SequenceReport:
    """Everything computed for one sequence."""

    errors: SequenceErrors
    ate_rmse: float
    rpe: RpeResult
    num_poses: int

    @property
    def t_rel(self) -> float:
        return self.errors.t_rel

    @property
    def r_rel(self) -> float:
        return self.errors.r_rel

    @property
    def segments(self) -> int:
        return self.errors.num_segments

    def to_dict(self, *, segments: bool = False) -> dict:
        out = self.errors.to_dict(segments=segments)
        out["ate_rmse"] = finite_or_none(self.ate_rmse)
        out["rpe"] = self.rpe.to_dict()
        out["poses"] = self.num_poses
        return out


@dataclass(frozen=True)
class KittiReport:
    """Per-sequence results and the pooled (segment-weighted, ``stats.txt``) mean."""

    sequences: dict[str, SequenceReport]
    pooled: SequenceErrors
    align: str | None = None
    settings: dict = field(default_factory=dict)

    def to_dict(self, *, segments: bool = False) -> dict:
        return {
            "sequences": {k: v.to_dict(segments=segments) for k, v in self.sequences.items()},
            "pooled": self.pooled.to_dict(),
            "units": {
                "t_rel": Unit.percent.value,
                "r_rel": Unit.deg_per_100m.value,
                "ate_rmse": Unit.meters.value,
            },
            "settings": dict(self.settings, ate_align=self.align or "none"),
        }


def _seq_key(name: str) -> tuple:
    return (0, int(name), name) if name.isdigit() else (1, 0, name)


def kitti_evaluate(
    pairs: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    step_size: int = KITTI_STEP_SIZE,
    lengths: Sequence[float] = KITTI_LENGTHS,
    frame_period: float = KITTI_FRAME_PERIOD,
    single_precision: bool = True,
    align: str | None = None,
    rpe_delta: int = 1,
) -> KittiReport:
    """Evaluate several sequences ``{id: (gt_poses, est_poses)}`` like the devkit's ``eval``.

    Sequences are processed in ascending id order (numeric ids numerically), which is also
    the order segments are pooled in. ``align`` applies to the ATE only (the relative
    errors are invariant to a rigid alignment, as in the devkit).
    """
    reports: dict[str, SequenceReport] = {}
    for sid in sorted(pairs, key=_seq_key):
        gt, est = pairs[sid]
        try:
            G, P = validate_pose_pair(gt, est)
            errs = _sequence_errors(
                G, P, step_size=step_size, lengths=lengths, frame_period=frame_period,
                single_precision=single_precision,
            )
        except EliotError as exc:
            raise EliotError(f"sequence {sid}: {exc.reason}") from None
        reports[sid] = SequenceReport(
            errors=errs,
            # an alignment needs 2 poses at least; a 1-pose sequence has no ATE then
            ate_rmse=_ate_rmse(G, P, align) if len(G) >= 2 or align in (None, "none") else math.nan,
            rpe=_rpe(G, P, rpe_delta),
            num_poses=len(G),
        )
    pooled = pool_errors([r.errors for r in reports.values()]) if reports else empty_errors(single_precision)
    settings = {
        "step_size": step_size,
        "lengths": [float(x) for x in lengths],
        "frame_period": frame_period,
        "single_precision": single_precision,
        "rpe_delta": rpe_delta,
    }
    return KittiReport(reports, pooled, align if align not in (None, "none") else None, settings)


def merge_reports(reports: Sequence[KittiReport]) -> KittiReport:
    """One report of the sequences of several (each sequence in one of them, all with the
    same settings), pooled as :func:`kitti_evaluate` of all the sequences at once would: the
    same per-sequence results and the same ``pooled`` mean, without evaluating again."""
    if not reports:
        raise EliotError("no reports to merge")
    first = reports[0]
    merged: dict[str, SequenceReport] = {}
    for r in reports:
        if r.settings != first.settings or r.align != first.align:
            raise EliotError("reports with different metric settings cannot be pooled")
        for sid, seq in r.sequences.items():
            if sid in merged:
                raise EliotError(f"sequence {sid} is in two reports")
            merged[sid] = seq
    merged = {sid: merged[sid] for sid in sorted(merged, key=_seq_key)}
    pooled = pool_errors([r.errors for r in merged.values()]) if merged else first.pooled
    return KittiReport(merged, pooled, first.align, dict(first.settings))
