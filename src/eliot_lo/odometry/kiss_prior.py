"""ELiOT's motion as the prediction of KISS-ICP's scan-to-map registration (``eliot_kiss``).

KISS-ICP (Vizzo et al., "KISS-ICP: In Defense of Point-to-Point ICP", RA-L 2023) registers
each scan against a local voxel map, point to point, with a robust kernel and a
correspondence threshold that adapts to how wrong its motion prediction has been. That
prediction is constant velocity, ``T_pred = T_{k-1} @ T_{k-2}_{k-1}``, wrong wherever the
motion between scans changes: after a dropped scan, at a hard stop, in a sharp turn, at a
low scan rate. ELiOT predicts ``T_{k-1}_k`` from the two scans alone (no motion model).

:class:`EliotKissEstimator` runs KISS-ICP's own pipeline, through the ``kiss_icp``
package's classes (``KissICP``: preprocessor, voxelization, ``VoxelHashMap``, adaptive
threshold, ``Registration``; with ``deskew`` the estimator base deskews each scan before
the network and KISS-ICP see it, :meth:`~eliot_lo.odometry.base.Estimator.deskew_scan`), and
chooses the start of each scan's registration by the rule below, then refines the result.
Where it keeps the constant-velocity start on evenly spaced scans, every step up to the
refinement is the ``kiss_icp`` method's.

The constant-velocity prediction ``T_cv`` is KISS-ICP's (``last_pose @ last_delta``), with
one change (``time_scaled_prediction``, on by default): where the scan's time gap differs from
the gap ``last_delta`` spans by more than ``time_gap_tolerance`` (a dropped scan, an uneven
rate; known from the timestamps), ``last_delta`` is repeated at the same velocity over the new
gap (``exp(r log(last_delta))``, ``r`` the ratio of the gaps). KISS-ICP counts scans: after a
dropped scan its prediction is short by a scan's motion, and on the scan after that, long by
one. Why it matters for speed as well: KISS-ICP's registration from a start 0.5 m off takes
about three times the iterations of one from a start a few centimetres off
(``benchmarks/results/2026-12-22-cpu2/eliot_kiss_start_cost.md``). Scans without timestamps
and evenly spaced scans get KISS-ICP's prediction as it is.

The rule (settings of :class:`EliotKissConfig`; ``last_result["start"]`` says which case):

1. ``agree``. The network's prediction ``T_net = T_world_ref @ T_ref_k`` (``ref``: the last
   registered scan) and the constant-velocity one ``T_cv`` differ by ``inv(T_cv) @ T_net``.
   Within ``agree_translation`` (m) and ``agree_rotation`` (deg): one registration, from
   ``T_cv``. With the refinement on (``agreed_registration='refinement'``, the default) that
   registration is the refinement's alone (step 5, from ``T_cv``; ``last_result["kiss_icp"]``
   is False): its result replaces KISS-ICP's anyway, and KISS-ICP's registration from a start
   both predictions agree on lands within millimetres of the same pose, so leaving it out
   saves a fifth to a third of the frame's CPU (with the iteration cap of
   :class:`EliotKissICPConfig`) for the same trajectory
   (``benchmarks/results/2026-12-22-cpu2/eliot_kiss_agreed.md``). The network's prediction
   is then awaited before any registration (the worker runs ahead on the frames handed over
   with it). Where the refinement refuses, the scan takes steps 2-4 as below. With
   ``'kiss_icp'``, or without the refinement: KISS-ICP's registration (without the
   refinement, the ``kiss_icp`` method's poses, to rounding).
2. ``confirm`` / ``confirm_network``. Otherwise KISS-ICP registers from ``T_cv`` first; where
   ``T_net`` lies within ``confirm_translation`` and ``confirm_rotation`` of that result,
   the network confirms it: one minimum, one registration. The result is kept, and the
   adaptive threshold is updated from whichever start was closer to it in KISS-ICP's own
   error measure (:meth:`EliotKissEstimator.model_error`; ``confirm_network``: the
   network's). Why the gate can be that wide: a second minimum lies a street feature's
   spacing away (metres), while the network's error is centimetres (the frames mode of
   ``bench_eliot_kiss.py`` writes the distance of each frame as ``net_to_result_cv``).
3. Otherwise the network's start is registered too, against the same map, threshold and kernel.
   ``both`` / ``both_network``: results within :data:`SAME_MINIMUM` of each other are one
   minimum; the result kept is the one from the start that was closer to it, in KISS-ICP's
   own error measure (:meth:`EliotKissEstimator.model_error`).
4. ``network`` / ``constant_velocity``: two minima. Each result is scored by its residual
   against the map (:meth:`EliotKissEstimator.residuals`: the mean over the registered source
   points of ``min(d, tau)^2``, ``d`` the distance to the nearest map point, ``tau`` this
   scan's correspondence distance, 3 sigma). The network's is kept unless the
   constant-velocity result's residual is lower by more than ``switch_margin``.
5. ``refine`` (:class:`RefineConfig`, on by default). The kept result is the start of a
   GICP registration (Segal et al., RSS 2009; small_gicp's voxelized GICP, Koide et al.,
   ICRA 2021) of the scan against the refinement's own map: a ``small_gicp.GaussianVoxelMap``
   of the scans registered so far, each downsampled to ``downsampling_resolution`` with a
   covariance per point from its ``num_neighbors`` nearest neighbours, inserted at its
   refined pose, one Gaussian per ``voxel_resolution`` voxel, voxels no scan touched for
   ``lru_horizon`` scans dropped. The refined pose is the scan's pose, and the one KISS-ICP's
   threshold, map and motion model are updated with (below). A refinement with fewer than
   ``min_inliers`` correspondences, not a rigid transform, or farther than
   ``max_correction`` from KISS-ICP's result is refused: KISS-ICP's result is kept
   (``last_result["refine"]`` says what happened; in step 1 without KISS-ICP, the correction
   is measured from ``T_cv`` and a refused one sends the scan to steps 2-4). Where KISS-ICP
   registered the scan (steps 2-4), a refined pose that aligns the scan with the previous
   scan worse than KISS-ICP's result, by more than ``check_margin`` of a trimmed chamfer
   residual, is refused too (``check_previous``): the refinement is one more registration,
   and on the real HDL-32 pair of ``tests/data`` it turned KISS-ICP's pose 0.33 deg away from
   the reference while aligning the two scans 3 % worse. Why the refinement: KISS-ICP registers the scan
   subsampled at 1.5 voxel sizes (1.5 m at its default 100 m range), point to point;
   GICP's plane-to-plane terms on a scan six times finer pin down the rotation that so
   sparse a point-to-point fit leaves loose, and a map, unlike the previous scan alone,
   holds the drift down (GICP scan to previous scan converges to the ``gicp`` method's
   trajectory from any start near it: ``eliot_gicp``'s figures are ``gicp``'s).

The adaptive threshold is then updated with the deviation of the kept (refined) result
from the start it came from. That is where the network's value lies for KISS-ICP: with
constant velocity alone, every miss (a dropped scan, a stop) widens the threshold and the
kernel of all later registrations, which makes them less precise; a start that was right
does not.
``start: constant_velocity`` leaves the network out (with ``refine.enabled`` and
``time_scaled_prediction`` false: KISS-ICP, for comparisons); ``start: network`` always
registers from the network's prediction alone.

The settings' values and the per-frame evidence behind them come from
``benchmarks/bench_eliot_kiss.py`` (its ``frames`` mode registers both starts on every
frame and writes predictions, results, residuals and ground-truth errors); the
refinement's, from its ``table`` mode with ``--options``
(``benchmarks/results/2026-12-18-cpu2/eliot_kiss_refine.md``).

Input contract: what ``kiss_icp`` refuses (:func:`~eliot_lo.odometry.base.as_scan`, at
least 10 points) and what ``eliot`` refuses (a scan its range crop empties), with the same
messages; missing weights or weights of another model contract: :class:`EliotError` when
the estimator is built, before the first frame.
"""

from __future__ import annotations

import os
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from eliot_lo.core.geometry import inverse, is_se3, orthonormalize, rotation_angle, transform_points
from eliot_lo.odometry.base import Estimator
from eliot_lo.odometry.classic import (
    KissICPConfig,
    RegistrationSettings,
    kiss_icp_align,
    kiss_icp_config,
    kiss_icp_frame,
    kiss_icp_update,
    require_kiss_icp,
)
from eliot_lo.odometry.learned import (
    EliotConfig,
    EliotPredictor,
    ReadsIntensity,
    hybrid_keypoints_field,
    own_deskew,
)

__all__ = ["EliotKissConfig", "EliotKissEstimator", "EliotKissICPConfig", "RefineConfig", "SAME_MINIMUM"]

#: two registration results closer than this (m, deg) are one minimum: they differ only
#: by where the iterations stopped
SAME_MINIMUM = (0.05, 0.5)


class RefineConfig(RegistrationSettings):
    """Settings of the GICP refinement of each KISS-ICP result (rule step 5 of the module
    docstring): the scan's downsampling, covariances and convergence
    (:class:`~eliot_lo.odometry.classic.RegistrationSettings`, ``gicp``'s defaults), and the
    refinement's map."""

    enabled: bool = Field(True, description="refine each KISS-ICP result by GICP against the refinement's map")
    voxel_resolution: float = Field(1.0, gt=0, description="m; the map's voxels, one Gaussian each")
    lru_horizon: int = Field(100, ge=1, description="scans; a map voxel no scan touched for this many is dropped")
    max_correction: float = Field(
        1.0, gt=0, description="m; a refined pose farther than this from KISS-ICP's result: refused, KISS-ICP's kept"
    )
    check_previous: bool = Field(True, description=(
        "where KISS-ICP registered the scan (rule steps 2-4), the refined pose is refused where it aligns the "
        "scan with the previous scan worse than KISS-ICP's result by more than check_margin (the trimmed chamfer "
        "residual of both downsampled scans, tau = check_distance): KISS-ICP's result is kept"))
    check_distance: float = Field(1.0, gt=0, description="m; tau of check_previous (a point counts at most tau^2)")
    check_margin: float = Field(0.02, ge=0, description=(
        "check_previous: the share by which the refined pose's residual may exceed KISS-ICP's (refinements that "
        "help change it by well under 1 %: residuals of both poses differ by 0.1-0.2 % on the turning test drive "
        "where the refinement halves the rotation error; by 3.3 % on the real HDL-32 pair, where it turns the "
        "pose 0.33 deg away from KISS-ICP's and the reference)"))


class EliotKissICPConfig(KissICPConfig):
    """KISS-ICP's settings inside ``eliot_kiss``: the ``kiss_icp`` method's, except that a
    registration stops after ``max_num_iterations`` 50 (KISS-ICP's default: 500). Why: its
    result is only the start of the refinement (rule step 5), and a registration that has
    not converged by then is one from a start far from its minimum, or one circling the
    minimum without meeting the convergence criterion. On the hard-stops drive of
    ``bench_eliot_kiss.py`` (``46``) registrations from the network's start took up to 2.7 s
    (500 iterations; 235 ms on average); capped at 50, at most 0.25 s (124 ms on average),
    and the rule kept the right result on every frame with two minima, for the same
    trajectory (``benchmarks/results/2026-12-22-cpu2/eliot_kiss_agreed.md``)."""

    max_num_iterations: int = Field(50, ge=1, description="per registration (KISS-ICP's default: 500)")


class EliotKissConfig(EliotConfig):
    """ELiOT settings, KISS-ICP's (:class:`KissICPConfig`) and the start rule's."""

    keypoints: int | None = hybrid_keypoints_field()

    batch_size: int = Field(
        4, ge=1,
        description="frames handed over at a time in an offline run: with overlap='process' the "
        "network computes the later frames' motions while KISS-ICP registers the first (the same "
        "poses for any value)",
    )

    kiss: EliotKissICPConfig = Field(default_factory=EliotKissICPConfig)
    start: Literal["rule", "network", "constant_velocity"] = Field(
        "rule",
        description="'rule': the two-start rule of the module docstring; 'network': always from the "
        "network's prediction; 'constant_velocity': KISS-ICP's own prediction (the network unused)",
    )
    agree_translation: float = Field(
        0.1, ge=0, description="m; predictions closer than this and agree_rotation: one start (KISS-ICP's)"
    )
    agree_rotation: float = Field(0.5, ge=0, description="deg; see agree_translation")
    agreed_registration: Literal["refinement", "kiss_icp"] = Field(
        "refinement",
        description="where the two predictions agree (rule step 1), which registration takes the scan from "
        "the constant-velocity start: 'refinement': the GICP refinement alone (its result replaces KISS-ICP's "
        "anyway; KISS-ICP's registration then runs only where the refinement refuses); 'kiss_icp': KISS-ICP's "
        "registration, then the refinement; without the refinement always 'kiss_icp'",
    )
    confirm_translation: float = Field(
        0.2, ge=0,
        description="m; a network prediction closer than this and confirm_rotation to KISS-ICP's result "
        "from the constant-velocity start confirms it: no second registration",
    )
    confirm_rotation: float = Field(0.5, ge=0, description="deg; see confirm_translation")
    time_scaled_prediction: bool = Field(
        True,
        description="scale the constant-velocity prediction by the ratio of the scan's time gap to the gap "
        "of the motion it repeats, from the timestamps, where the two differ by more than time_gap_tolerance "
        "(a dropped scan, an uneven rate); KISS-ICP's own prediction counts scans, not seconds",
    )
    time_gap_tolerance: float = Field(
        0.25, ge=0, description="fraction; gaps closer than this to the one before keep KISS-ICP's prediction as it is"
    )
    switch_margin: float = Field(
        0.1, ge=0, lt=1,
        description="where the two starts reach different minima, the constant-velocity result "
        "replaces the network's only when its residual is lower by more than this fraction",
    )
    refine: RefineConfig = Field(default_factory=RefineConfig)
    overlap: Literal["process", "thread", "off"] = Field(
        "process",
        description="where the network runs while KISS-ICP registers from the constant-velocity start: "
        "'process': a worker process (NetworkWorker; KISS-ICP's bindings hold Python's lock, which "
        "stalls a thread; a worker thread where the OS is not POSIX), 'thread': a worker thread, "
        "'off': after it, on the caller's thread; the refinement's preprocessing of the scan runs "
        "on a worker thread unless 'off'; the same poses in every case",
    )

    @field_validator("overlap", mode="before")
    @classmethod
    def _overlap_bool(cls, v):  # true / false of config files written before the three modes
        return {True: "process", False: "off"}.get(v, v) if isinstance(v, bool) else v


def _done(value):
    """The result of a future (the worker's call), or ``value`` itself."""
    return value.result() if hasattr(value, "result") else value


def _apart(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of ``inv(A) @ B``."""
    D = inverse(A) @ B
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(rotation_angle(D)))


def _within(A: np.ndarray, B: np.ndarray, t_max: float, r_max: float) -> bool:
    t, r = _apart(A, B)
    return t < t_max and r < r_max


class EliotKissEstimator(ReadsIntensity, Estimator):
    """KISS-ICP whose registration starts where the rule of the module docstring says."""

    name = "eliot_kiss"
    batched = True  # the network's motions of one call in one batch (EliotPredictor.motions)

    #: compute both results' residuals on every frame registered from two starts, not only
    #: where they reach two minima (for the benchmark's per-frame diagnostics)
    diagnostics: bool = False

    def __init__(self, cfg: EliotKissConfig):
        super().__init__()
        require_kiss_icp(self.name)
        self.cfg = cfg
        self.deskew = own_deskew(self.name, cfg.deskew, "kiss", cfg.kiss.deskew, "KISS-ICP")
        self.net = EliotPredictor(cfg)  # weights refused here, before the first frame
        self._kiss = self._build()
        self._T_world_ref: np.ndarray | None = None
        self._t_ref: float | None = None  # the timestamp of KISS-ICP's last_pose
        self._gap_ref: float | None = None  # the seconds KISS-ICP's last_delta spans
        self.last_result: dict[str, Any] = {}
        self._refine_map = None  # the refinement's small_gicp.GaussianVoxelMap (after the first scan)
        self._last_cloud = None  # (cloud, T_world, KdTree) of the last scan inserted into that map
        self._worker = None  # the worker threads (overlap)
        self._pending = None  # the network's last call on a worker
        self._process = None  # the network's worker process (overlap='process')
        if cfg.overlap == "process" and cfg.start != "constant_velocity" and os.name == "posix":
            from eliot_lo.odometry.worker import NetworkWorker

            self._process = NetworkWorker(cfg, threads=max(1, (cfg.num_threads or 2) - 1))

    def _build(self):
        from kiss_icp.kiss_icp import KissICP

        return KissICP(kiss_icp_config(self.cfg.kiss))

    @property
    def batch_size(self) -> int:
        return self.cfg.batch_size

    # ------------------------------------------------------------------ estimator hooks

    def _prepare(self, scan):
        return scan, self.net.prepare(scan)  # the network's crop refuses what eliot refuses

    def _batch(self, prepared):
        """The network's motions of the frames (T_ref_k each; None for the very first scan):
        with ``overlap='process'`` one call a frame, all sent to the worker process at once,
        so it computes the next frames' while :meth:`_register` registers the first (each
        frame waits for its own after its constant-velocity registration); on the worker
        thread (``'thread'``) or here (``'off'``), one call for all."""
        inputs = [p for _, p in prepared]
        if self._process is not None:  # one call a frame: the process runs ahead of _register
            return [(scan, self._process.submit([p]), 0) for scan, p in prepared]
        if self.cfg.overlap != "off":
            motions = self._pending = self._pool().submit(self.net.motions, inputs)
        else:
            motions = self.net.motions(inputs)
        return [(scan, motions, i) for i, (scan, _) in enumerate(prepared)]

    def _pool(self):
        """The worker threads of ``overlap``: the network's call, and the refinement's
        preprocessing of the scan (small_gicp releases the GIL) while KISS-ICP registers."""
        if self._worker is None:
            from concurrent.futures import ThreadPoolExecutor

            self._worker = ThreadPoolExecutor(max_workers=2, thread_name_prefix="eliot_kiss-worker")
        return self._worker

    def _register(self, item, timestamp, T_world_pred):
        scan, motions, i = item
        kiss = self._kiss
        frame = kiss.preprocessor.preprocess(kiss_icp_frame(self.cfg.kiss, scan), np.zeros(0), kiss.last_delta)
        refining = self.cfg.refine.enabled
        if refining and self.cfg.overlap != "off":
            cloud = self._pool().submit(self._refine_cloud, frame)
        elif refining:
            cloud = self._refine_cloud(frame)
        source, frame_downsample = kiss.voxelize(frame)
        sigma = float(kiss.adaptive_threshold.get_threshold())
        T_cv = kiss.last_pose @ self._repeated_motion(kiss.last_delta, timestamp)  # KISS-ICP's, time-scaled
        chosen = self._agreed(cloud, T_cv, motions, i) if self._may_skip_kiss() else None
        if chosen is None:
            # every case but start='network' registers from T_cv (while the network runs, unless
            # _agreed already waited for it)
            R_cv = None if self.cfg.start == "network" else self._align(source, T_cv, sigma)
            T_net = self._network(motions, i)
            T_new, T_start, info = self._choose(source, sigma, T_cv, R_cv, T_net)
            if refining:
                T_new, info["refine"] = self.refine(_done(cloud), T_new, check=self.cfg.refine.check_previous)
        else:
            T_new, T_start, info, T_net = chosen
        kiss_icp_update(kiss, frame_downsample, T_start, T_new)
        self._gap_ref = None if timestamp is None or self._t_ref is None else float(timestamp) - self._t_ref
        self._t_ref = None if timestamp is None else float(timestamp)
        self._T_world_ref = T_new.copy()
        self.last_result = dict(info, sigma=sigma, T_cv=T_cv, T_net=T_net)
        return T_new

    def _network(self, motions, i: int) -> np.ndarray | None:
        """``T_world_k`` the network predicts for frame ``i`` of a call (waits for it)."""
        T_ref_k = _done(motions)[i]
        return None if T_ref_k is None or self._T_world_ref is None else self._T_world_ref @ T_ref_k

    def _may_skip_kiss(self) -> bool:
        """Whether rule step 1 may leave KISS-ICP's registration out (``agreed_registration``)."""
        c = self.cfg
        return (c.agreed_registration == "refinement" and c.refine.enabled and c.start == "rule"
                and not self.diagnostics and self._refine_map is not None and not self._kiss.local_map.empty())

    def _agreed(self, cloud, T_cv, motions, i):
        """Rule step 1 with ``agreed_registration='refinement'``: where ``T_net`` agrees with
        ``T_cv``, the refinement registers the scan from ``T_cv`` ->
        ``(T_world_k, T_cv, info, T_net)``; None where they disagree or the refinement
        refuses the result (then the scan takes the rule's other steps)."""
        T_net = self._network(motions, i)
        if T_net is None or not _within(T_cv, T_net, self.cfg.agree_translation, self.cfg.agree_rotation):
            return None
        scan = _done(cloud)
        T, refined = self.refine(scan, T_cv, insert=False)
        if not refined["refined"]:
            return None
        self._insert(scan, T)
        return T, T_cv, {"start": "agree", "kiss_icp": False, "refine": refined}, T_net

    def _on_skip(self, T_world_pred, timestamp):
        if self._poses:  # KISS-ICP's model carries the pose forward; the map and reference stay
            self._kiss.last_pose = T_world_pred.copy()
            self._t_ref = None if timestamp is None else float(timestamp)

    def _repeated_motion(self, delta: np.ndarray, timestamp: float | None) -> np.ndarray:
        """The motion the constant-velocity prediction repeats: KISS-ICP's ``last_delta``,
        or, with ``time_scaled_prediction`` where this scan's gap differs from the one
        ``last_delta`` spans by more than ``time_gap_tolerance``, ``exp(r log(last_delta))``
        with ``r`` the ratio of the gaps (the same velocity over the new gap)."""
        if not self.cfg.time_scaled_prediction or timestamp is None or self._t_ref is None or not self._gap_ref:
            return delta
        r = (float(timestamp) - self._t_ref) / self._gap_ref
        if r <= 0 or abs(r - 1.0) <= self.cfg.time_gap_tolerance:
            return delta
        from eliot_lo.odometry.deskew import se3_exp, se3_log

        return se3_exp(r * se3_log(delta))

    def _reset(self):
        if self._process is not None:  # waits for a call in flight, clears its reference
            self._process.reset()
        elif self._pending is not None:  # a network call still running holds the reference
            self._pending.exception()
        self._pending = None
        self._kiss = self._build()
        self.net.reset()
        self._T_world_ref = None
        self._t_ref = self._gap_ref = None
        self._refine_map = None
        self._last_cloud = None
        self.last_result = {}

    def config(self) -> dict[str, Any]:
        out = {"method": self.name, **self.net.config()}
        out["kiss"] = self.cfg.kiss.model_dump()
        for key in ("start", "agree_translation", "agree_rotation", "agreed_registration", "confirm_translation",
                    "confirm_rotation", "time_scaled_prediction", "time_gap_tolerance", "switch_margin", "overlap"):
            out[key] = getattr(self.cfg, key)
        out["refine"] = self.cfg.refine.model_dump()
        return out

    # ------------------------------------------------------------------ the refinement

    def _refine_cloud(self, frame: np.ndarray):
        """The scan KISS-ICP registers (``(N, 3)``, its preprocessor's output) as the
        refinement registers it: ``(small_gicp.PointCloud, small_gicp.KdTree)``, downsampled,
        with covariances, and the tree they were estimated with (``check_previous`` reuses it)."""
        import small_gicp

        c = self.cfg.refine
        cloud, tree = small_gicp.preprocess_points(
            np.ascontiguousarray(frame, dtype=np.float64), downsampling_resolution=c.downsampling_resolution,
            num_neighbors=c.num_neighbors, num_threads=c.num_threads,
        )  # fmt: skip
        return cloud, tree

    def _insert(self, scan, T: np.ndarray) -> None:
        """Insert a scan (:meth:`_refine_cloud`) into the refinement's map at ``T``; it becomes
        the previous scan of ``check_previous``."""
        self._refine_map.insert(scan[0], T)
        self._last_cloud = (scan[0], T.copy(), scan[1])

    def _previous_residuals(self, cloud, poses: list[np.ndarray]) -> list[float]:
        """As :meth:`residuals`, against the last inserted scan instead of KISS-ICP's map:
        for each ``T_world_k`` of ``poses``, the mean over the scan's points of
        ``min(d, tau)^2``, ``d`` the distance to the nearest point of that scan, ``tau`` the
        refinement's ``check_distance`` (one nearest-neighbour pass for all poses)."""
        _, T_prev, tree = self._last_cloud
        points = np.asarray(cloud.points())[:, :3]
        y = np.concatenate([transform_points(inverse(T_prev) @ T, points) for T in poses])
        _, d2 = tree.batch_nearest_neighbor_search(y, num_threads=self.cfg.refine.num_threads)
        tau2 = float(self.cfg.refine.check_distance) ** 2
        trimmed = np.minimum(np.asarray(d2, dtype=np.float64), tau2).reshape(len(poses), len(points))
        return [float(r) for r in trimmed.mean(axis=1)]

    def refine(self, scan, T_kiss: np.ndarray, *, insert: bool = True,
               check: bool = False) -> tuple[np.ndarray, dict[str, Any]]:  # fmt: skip
        """Rule step 5 for a scan prepared by :meth:`_refine_cloud` and KISS-ICP's result
        ``T_kiss`` (``T_world_k``) -> ``(T_world_k, info)``; the scan is inserted into the
        refinement's map at the pose returned. ``info``: ``refined`` (whether the GICP result
        was kept), ``correction`` (m, deg from ``T_kiss``; None where the result was not
        rigid or had too few inliers), ``iterations``, ``num_inliers``, ``points``; the first
        scan (an empty map) and a scan with fewer than ``num_neighbors`` points after the
        downsampling (no covariances to register: not inserted) keep ``T_kiss``. With
        ``insert=False`` the map is left as it is (no scan inserted, no map started): the caller
        inserts the scan where it keeps the result. With ``check`` (``check_previous``, where
        KISS-ICP registered the scan) a refined pose that aligns the scan with the previous
        one worse than ``T_kiss`` does is refused too (``info["previous"]``: both residuals)."""
        import small_gicp

        c = self.cfg.refine
        cloud = scan[0]
        if cloud.size() < c.num_neighbors:
            return T_kiss, {"refined": False, "points": int(cloud.size())}
        if self._refine_map is None:  # the first scan starts the map (not with insert=False: no empty map)
            if insert:
                self._refine_map = small_gicp.GaussianVoxelMap(c.voxel_resolution)
                self._refine_map.set_lru(horizon=c.lru_horizon)
                self._insert(scan, T_kiss)
            return T_kiss, {"refined": False, "points": int(cloud.size())}
        res = small_gicp.align(
            self._refine_map, cloud, init_T_target_source=T_kiss, num_threads=c.num_threads,
            max_iterations=c.max_iterations, rotation_epsilon=c.rotation_epsilon,
            translation_epsilon=c.translation_epsilon,
        )  # fmt: skip
        T = np.array(res.T_target_source, dtype=np.float64)
        info = {"points": int(cloud.size()), "iterations": int(res.iterations), "num_inliers": int(res.num_inliers)}
        ok = res.num_inliers >= c.min_inliers and is_se3(T, atol=1e-4)
        info["correction"] = _apart(T_kiss, T) if ok else None
        info["refined"] = ok and info["correction"][0] <= c.max_correction
        if info["refined"] and check and self._last_cloud is not None:
            r_refined, r_kiss = self._previous_residuals(cloud, [T, T_kiss])
            info["previous"] = {"refined": r_refined, "kiss_icp": r_kiss}
            info["refined"] = r_refined <= (1.0 + c.check_margin) * r_kiss
        if info["refined"]:
            T[:3, :3] = orthonormalize(T[:3, :3])
        else:
            T = T_kiss
        if insert:
            self._insert(scan, T)
        return T, info

    # ------------------------------------------------------------------ the rule

    def _align(self, source: np.ndarray, T_start: np.ndarray, sigma: float) -> np.ndarray:
        return kiss_icp_align(self._kiss, source, T_start, sigma)

    def _choose(self, source, sigma, T_cv, R_cv, T_net) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """``(T_world_k, the start it came from, info)`` by the rule of the module docstring;
        ``R_cv``: the registration from ``T_cv`` (None with ``start='network'``)."""
        cfg = self.cfg
        if cfg.start == "network" and T_net is not None:
            return self._align(source, T_net, sigma), T_net, {"start": "network"}
        if R_cv is None:  # start='network' on the first scans: nothing to predict from yet
            R_cv = self._align(source, T_cv, sigma)
        if T_net is None or cfg.start == "constant_velocity" or self._kiss.local_map.empty():
            return R_cv, T_cv, {"start": "constant_velocity"}
        agree = _within(T_cv, T_net, cfg.agree_translation, cfg.agree_rotation)
        if agree and not self.diagnostics:
            return R_cv, T_cv, {"start": "agree"}
        confirmed = _within(R_cv, T_net, cfg.confirm_translation, cfg.confirm_rotation)
        if confirmed and not self.diagnostics:
            return self._confirm(T_cv, R_cv, T_net, {})
        R_net = self._align(source, T_net, sigma)
        info: dict[str, Any] = {"R_cv": R_cv, "R_net": R_net}
        same = _within(R_cv, R_net, *SAME_MINIMUM)
        if self.diagnostics or not same:
            info["residual_cv"], info["residual_net"] = self.residuals(source, [R_cv, R_net], 3.0 * sigma)
        if agree:  # only in diagnostics: the gate would have kept KISS-ICP's single start
            return R_cv, T_cv, dict(info, start="agree")
        if confirmed:  # only in diagnostics: what the confirmation would have kept
            return self._confirm(T_cv, R_cv, T_net, info)
        if same:  # one minimum: credit the prediction that was closer to it
            closer_net = self.model_error(T_net, R_net) < self.model_error(T_cv, R_cv)
            return (R_net, T_net, dict(info, start="both_network")) if closer_net else (
                R_cv, T_cv, dict(info, start="both"))
        if info["residual_cv"] < (1.0 - cfg.switch_margin) * info["residual_net"]:
            return R_cv, T_cv, dict(info, start="constant_velocity")
        return R_net, T_net, dict(info, start="network")

    def _confirm(self, T_cv, R_cv, T_net, info) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """Rule step 2: KISS-ICP's result, credited to the start closer to it."""
        if self.model_error(T_net, R_cv) < self.model_error(T_cv, R_cv):
            return R_cv, T_net, dict(info, start="confirm_network")
        return R_cv, T_cv, dict(info, start="confirm")

    def model_error(self, T_start: np.ndarray, T: np.ndarray) -> float:
        """KISS-ICP's measure of a prediction's error (its adaptive threshold's): the
        displacement, in m, of a point at ``max_range`` by ``inv(T_start) @ T``."""
        t, r = _apart(T_start, T)
        return t + 2.0 * self.cfg.kiss.max_range * float(np.sin(np.radians(r) / 2.0))

    def residuals(self, source: np.ndarray, poses: list[np.ndarray], tau: float) -> list[float]:
        """How well each ``T_world_k`` of ``poses`` aligns the voxelized scan ``source`` with
        the map (before this scan is added): the mean over the source points of
        ``min(d, tau)^2``, ``d`` the distance to the nearest map point (a trimmed chamfer
        distance: a point counts at most ``tau^2``, so overlap and accuracy weigh on one
        scale)."""
        from scipy.spatial import cKDTree

        tree = cKDTree(np.asarray(self._kiss.local_map.point_cloud(), dtype=np.float64))
        out = []
        for T in poses:
            d, _ = tree.query(transform_points(T, source), k=1, distance_upper_bound=tau)
            out.append(float(np.mean(np.minimum(d, tau) ** 2)))
        return out
