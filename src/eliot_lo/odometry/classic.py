"""Classic registration baselines: frame-to-frame ICP / GICP and KISS-ICP.

Frame-to-frame methods (the classic rows of ELiOT's Table II: ICP point-to-point,
ICP point-to-plane, GICP) register scan ``k`` (source) to scan ``k-1`` (target) and chain the
motions ``T_{k-1}_k``:

* ``icp_pt2pt``: point-to-point ICP (Besl & McKay, PAMI 1992).
* ``icp_pt2pl``: point-to-plane ICP (Chen & Medioni, IVC 1992), normals of the target.
* ``gicp``: Generalized-ICP (Segal, Haehnel, Thrun, RSS 2009), plane-to-plane with
  per-point covariances.

Backends. ``small_gicp`` (Koide, "small_gicp: Efficient and parallel algorithms for point
cloud registration", JOSS 2024) is the default. Two ways of calling it are offered
(setting ``reuse_target``):

* ``True`` (default): each scan is preprocessed once with ``preprocess_points``
  (voxel downsampling, normals and covariances, a KdTree); the previous scan's preprocessed
  cloud and tree are reused as the target, so a frame costs one preprocessing and one
  alignment.
* ``False``: the one-call ``small_gicp.align(target_raw, source_raw, ...)``, which
  downsamples and builds the structures of both clouds on every call (simplest, slower).

``open3d`` reproduces the Open3D pipeline (``registration_icp`` with point-to-point /
point-to-plane estimation, ``registration_generalized_icp``) that the paper's baselines are
usually run with; it is an optional extra (``pip install eliot-lo[open3d]``). It has no use
for ``reuse_target``, ``num_threads``, ``rotation_epsilon`` and ``translation_epsilon``
and refuses them (:class:`~eliot_lo.errors.EliotError` naming the setting) unless they are
at their defaults.

One class per backend (:class:`SmallGicpBackend`, :class:`Open3dBackend`, chosen by
:data:`BACKENDS`) prepares scans and registers them; :class:`PairRegistration` holds the
target and the checks common to both.

Choices the paper leaves open, all settings of :class:`ClassicConfig`: the voxel size
(0.25 m, small_gicp's KITTI example), the correspondence distance (1 m), neighbours for
normals/covariances (20), the iteration cap and convergence thresholds, the range crop, and
the initial guess (constant velocity, as in KISS-ICP and small_gicp's odometry example).

Defaults against small_gicp's own: ``small_gicp.align(target, source)`` uses the same voxel
size, correspondence distance and convergence thresholds, but 10 neighbours for the
covariances and 20 iterations; 20 neighbours are the default here (less drift over a
sequence at the same per-pair error) and 30 iterations a cap. The measurements are in
``benchmarks/results/classic_defaults.md``; ``tests/test_odometry_defaults.py`` holds the
defaults on a simulated pair with known motion.

Scans that cannot be registered are refused with :class:`~eliot_lo.errors.EliotError`
before they reach the backend (which would print a warning per point): fewer than
``min_voxels`` points after the voxel downsampling.

``kiss_icp`` wraps the ``kiss-icp`` package (Vizzo et al., RA-L 2023): point-to-point ICP
against a local voxel map with an adaptive threshold, configured through its own
``KISSConfig``.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from eliot_lo.core.geometry import inverse, is_se3, orthonormalize, range_mask, transform_points
from eliot_lo.core.metrics import KITTI_FRAME_PERIOD
from eliot_lo.errors import EliotError
from eliot_lo.odometry.base import Estimator, FrameToFrameEstimator
from eliot_lo.odometry.deskew import DESKEW_HELP, deskew_at_rate, motion_rate, se3_exp, se3_log

__all__ = [
    "BACKENDS",
    "ClassicConfig",
    "FrameToFrameICP",
    "KissICPConfig",
    "KissICPEstimator",
    "Open3dBackend",
    "PairRegistration",
    "RegistrationSettings",
    "SmallGicpBackend",
    "crop_range",
    "kiss_icp_align",
    "kiss_icp_config",
    "kiss_icp_frame",
    "kiss_icp_update",
    "require_kiss_icp",
]

Registration = Literal["ICP", "PLANE_ICP", "GICP"]


class RegistrationSettings(BaseModel):
    """The scan preparation and convergence settings of a small_gicp-style registration:
    those of :class:`ClassicConfig` and of eliot_kiss's GICP refinement
    (:class:`~eliot_lo.odometry.kiss_prior.RefineConfig`)."""

    model_config = ConfigDict(extra="forbid")

    downsampling_resolution: float = Field(0.25, gt=0, description="voxel size (m)")
    num_neighbors: int = Field(20, ge=5, description="neighbours for normals / covariances")
    max_iterations: int = Field(30, ge=1)
    rotation_epsilon: float = Field(0.1 * np.pi / 180.0, gt=0, description="rad, convergence")
    translation_epsilon: float = Field(1e-3, gt=0, description="m, convergence")
    num_threads: int = Field(1, ge=1, description="backend threads (eliot odometry --threads)")
    min_inliers: int = Field(
        10, ge=0, description="fewer inlier correspondences: the registration failed, the guess is kept"
    )


class ClassicConfig(RegistrationSettings):
    """Settings of the frame-to-frame ICP / GICP baselines."""

    registration: Registration = "GICP"
    backend: Literal["small_gicp", "open3d"] = "small_gicp"
    reuse_target: bool = Field(True, description="small_gicp: reuse the previous scan's preprocessed cloud and KdTree")
    max_correspondence_distance: float = Field(1.0, gt=0, description="m")
    min_range: float = Field(0.0, ge=0, description="m; closer points are dropped")
    max_range: float | None = Field(None, gt=0, description="m; farther points are dropped (None: keep)")
    initial_guess: Literal["constant_velocity", "identity"] = "constant_velocity"
    deskew: bool = Field(False, description=DESKEW_HELP)
    deskew_iterations: int = Field(
        1, ge=0, description="frame-to-frame ICP with deskew: registrations after the first, each with both scans "
        "deskewed again by the motion just registered",
    )
    min_voxels: int = Field(
        100, ge=1, description="fewer points after voxel downsampling: the scan is refused (too small to register)"
    )
    max_correction: float | None = Field(
        5.0, gt=0, description=(
            "m; a result farther than this from the initial guess (or not a finite rigid "
            "transform) is a divergence: the guess is kept (None: accept any result)"
        ),
    )


def crop_range(points: np.ndarray, min_range: float = 0.0, max_range: float | None = None) -> np.ndarray:
    """Keep the points whose distance to the sensor lies in ``[min_range, max_range]``
    (:func:`~eliot_lo.core.geometry.range_mask`); no bound: ``points`` itself."""
    if min_range <= 0 and max_range is None:
        return points
    return points[range_mask(points[:, :3], min_range, max_range)]


class _Backend:
    """One registration library behind :class:`PairRegistration`: it prepares a scan
    (:meth:`prepare` -> ``(cloud, tree)``), registers a prepared source against a prepared
    target (:meth:`register`) and reads a prepared cloud's points back.

    ``ignores``: the :class:`ClassicConfig` settings the library has no use for, each with
    the reason; a setting among them that differs from its default is refused with
    :class:`EliotError` (naming it) before the library is imported, rather than ignored.
    """

    name: str = ""
    ignores: dict[str, str] = {}

    def __init__(self, cfg: ClassicConfig):
        self.refuse_ignored(cfg)
        self.cfg = cfg
        self._import()

    @classmethod
    def refuse_ignored(cls, cfg: ClassicConfig) -> None:
        """:class:`EliotError` for the first setting in :attr:`ignores` not at its default."""
        for setting, reason in cls.ignores.items():
            value, default = getattr(cfg, setting), ClassicConfig.model_fields[setting].default
            if value != default:
                raise EliotError(
                    f"backend '{cls.name}' ignores {setting} ({reason}): leave it at {default!r} "
                    f"(got {value!r}) or use backend='small_gicp'"
                )

    def _import(self) -> None:
        raise NotImplementedError

    def check_size(self, n: int, what: str) -> None:
        if n < self.cfg.min_voxels:
            raise EliotError(
                f"scan has {n} points {what}, at least {self.cfg.min_voxels} needed to register it (min_voxels)"
            )

    def _voxels(self) -> str:
        return f"after {self.cfg.downsampling_resolution:g} m voxel downsampling"

    def prepare(self, xyz: np.ndarray) -> tuple[Any, Any]:
        """``(cloud, tree)`` of ``(N, 3)`` float64 points (``tree`` None where there is none)."""
        raise NotImplementedError

    def register(self, target: tuple[Any, Any], source: Any, T_guess: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """``(T_target_source, info)`` of a prepared source cloud against a prepared target."""
        raise NotImplementedError

    def points(self, cloud: Any) -> np.ndarray:
        """(N, 3) float64 points of a prepared cloud."""
        raise NotImplementedError

    def nearest_sq_distances(self, target: tuple[Any, Any], y: np.ndarray) -> np.ndarray:
        """Squared distance from each point of ``y`` to its nearest target point."""
        from scipy.spatial import cKDTree

        return cKDTree(self.points(target[0])).query(y, k=1, workers=self.cfg.num_threads)[0] ** 2


class SmallGicpBackend(_Backend):
    """small_gicp: ``preprocess_points`` once per scan and the target's KdTree reused
    (``reuse_target``), or the one-call ``small_gicp.align`` on raw points."""

    name = "small_gicp"

    def _import(self) -> None:
        try:
            import small_gicp  # noqa: F401
        except ImportError as exc:  # pragma: no cover - a baselines extra
            raise EliotError("the classic baselines need small_gicp (pip install 'eliot-lo[baselines]')") from exc

    def prepare(self, xyz: np.ndarray) -> tuple[Any, Any]:
        import small_gicp

        cfg = self.cfg
        if not cfg.reuse_target:
            self.check_size(small_gicp.voxelgrid_sampling(xyz, cfg.downsampling_resolution).size(), self._voxels())
            return xyz, None
        cloud, tree = small_gicp.preprocess_points(
            xyz,
            downsampling_resolution=cfg.downsampling_resolution,
            num_neighbors=cfg.num_neighbors,
            num_threads=cfg.num_threads,
        )
        self.check_size(cloud.size(), self._voxels())
        return cloud, tree

    def register(self, target: tuple[Any, Any], source: Any, T_guess: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        import small_gicp

        cfg = self.cfg
        common = dict(
            init_T_target_source=T_guess,
            registration_type=cfg.registration,
            max_correspondence_distance=cfg.max_correspondence_distance,
            num_threads=cfg.num_threads,
            max_iterations=cfg.max_iterations,
            rotation_epsilon=cfg.rotation_epsilon,
            translation_epsilon=cfg.translation_epsilon,
        )
        target_cloud, target_tree = target
        if cfg.reuse_target:
            res = small_gicp.align(target_cloud, source, target_tree, **common)
        else:
            res = small_gicp.align(target_cloud, source, downsampling_resolution=cfg.downsampling_resolution, **common)
        info = {
            "converged": bool(res.converged),
            "iterations": int(res.iterations),
            "num_inliers": int(res.num_inliers),
            "error": float(res.error),
            "failed": False,
        }
        return np.asarray(res.T_target_source, dtype=np.float64), info

    def points(self, cloud: Any) -> np.ndarray:
        if isinstance(cloud, np.ndarray):  # reuse_target=False: the raw points
            return cloud[:, :3]
        return np.asarray(cloud.points(), dtype=np.float64)[:, :3]

    def nearest_sq_distances(self, target: tuple[Any, Any], y: np.ndarray) -> np.ndarray:
        tree = target[1]
        if tree is None:
            return super().nearest_sq_distances(target, y)
        _, d2 = tree.batch_knn_search(y, 1, num_threads=self.cfg.num_threads)
        return np.asarray(d2, dtype=np.float64).reshape(-1)


class Open3dBackend(_Backend):
    """Open3D's ``registration_icp`` (point-to-point / point-to-plane) and
    ``registration_generalized_icp``; each scan is prepared once (voxel downsampling,
    normals, covariances) and reused as the next target."""

    name = "open3d"
    ignores = {
        "reuse_target": "each scan is prepared once and reused as the target",
        "num_threads": "Open3D's registration runs on its own OpenMP threads",
        "rotation_epsilon": "Open3D converges on relative fitness and RMSE (1e-6)",
        "translation_epsilon": "Open3D converges on relative fitness and RMSE (1e-6)",
    }

    def _import(self) -> None:
        try:
            import open3d  # noqa: F401
        except ImportError as exc:
            raise EliotError(
                "backend 'open3d' needs the open3d package (pip install 'eliot-lo[open3d]'); "
                "use backend='small_gicp' otherwise"
            ) from exc

    def prepare(self, xyz: np.ndarray) -> tuple[Any, Any]:
        import open3d as o3d

        cfg = self.cfg
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
        pcd = pcd.voxel_down_sample(cfg.downsampling_resolution)
        self.check_size(len(pcd.points), self._voxels())
        if cfg.registration != "ICP":
            pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(cfg.num_neighbors))
        if cfg.registration == "GICP":
            pcd.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(cfg.num_neighbors))
        return pcd, None

    def register(self, target: tuple[Any, Any], source: Any, T_guess: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        import open3d as o3d

        cfg = self.cfg
        reg = o3d.pipelines.registration
        criteria = reg.ICPConvergenceCriteria(
            relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=cfg.max_iterations
        )
        if cfg.registration == "GICP":
            res = reg.registration_generalized_icp(
                source, target[0], cfg.max_correspondence_distance, T_guess,
                reg.TransformationEstimationForGeneralizedICP(), criteria,
            )
        else:
            estimation = (
                reg.TransformationEstimationPointToPoint()
                if cfg.registration == "ICP"
                else reg.TransformationEstimationPointToPlane()
            )
            res = reg.registration_icp(
                source, target[0], cfg.max_correspondence_distance, T_guess, estimation, criteria
            )
        n = len(np.asarray(res.correspondence_set))
        info = {"converged": True, "iterations": -1, "num_inliers": n, "error": float(res.inlier_rmse), "failed": False}
        return np.asarray(res.transformation, dtype=np.float64), info

    def points(self, cloud: Any) -> np.ndarray:
        return np.asarray(cloud.points, dtype=np.float64)


#: the backend class of each ``ClassicConfig.backend``
BACKENDS: dict[str, type[_Backend]] = {"small_gicp": SmallGicpBackend, "open3d": Open3dBackend}


class PairRegistration:
    """Scan-to-previous-scan registration, one scan at a time (shared by ``gicp`` and the
    ELiOT + GICP hybrid).

    ``set_target(points)`` stores a scan as the target; ``align(points, T_target_guess)``
    returns ``T_target_source`` for a new scan and makes it the next target.
    ``last_result`` holds ``converged``, ``iterations``, ``num_inliers`` and ``error`` of the
    last alignment. The library behind it is ``backend`` (:data:`BACKENDS`, one class each).
    """

    def __init__(self, cfg: ClassicConfig):
        self.cfg = cfg
        self.backend = BACKENDS[cfg.backend](cfg)
        self._target: tuple[Any, Any] | None = None  # the prepared target: (cloud, tree)
        self.last_result: dict[str, Any] = {}

    def reset(self) -> None:
        self._target = None
        self.last_result = {}

    @property
    def has_target(self) -> bool:
        return self._target is not None

    def _prepare(self, points: np.ndarray) -> tuple[Any, Any]:
        # (N, 3) float64: small_gicp reads (N, 4) as homogeneous, so intensity must not go in
        pts = crop_range(points, self.cfg.min_range, self.cfg.max_range)
        xyz = np.ascontiguousarray(pts[:, :3], dtype=np.float64)
        self.backend.check_size(len(xyz), "in range")
        return self.backend.prepare(xyz)

    def set_target(self, points: np.ndarray) -> None:
        self._target = self._prepare(points)

    def align(self, points: np.ndarray, T_target_guess: np.ndarray) -> np.ndarray:
        """``T_target_source`` of ``points`` w.r.t. the stored target; ``points`` becomes the
        target. The three steps below in one call."""
        source = self.prepare_source(points)
        T, self.last_result = self.refine(source, T_target_guess)
        self.advance(source)
        return T

    def prepare_source(self, points: np.ndarray) -> tuple[Any, Any]:
        """A scan preprocessed for :meth:`refine` (and, after :meth:`advance`, as the target)."""
        if self._target is None:
            raise EliotError("PairRegistration.align called before set_target")
        return self._prepare(points)

    def refine(self, source: tuple[Any, Any], T_target_guess: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Register a prepared source from ``T_target_guess`` -> ``(T_target_source, info)``;
        an implausible result (too few inliers, not rigid, beyond ``max_correction``) gives
        the guess back with ``info["failed"]`` True. The target stays as it is."""
        guess = np.asarray(T_target_guess, dtype=np.float64)
        T, info = self.backend.register(self._target, source[0], guess)
        if not self._plausible(T, guess, info):
            return guess.copy(), dict(info, failed=True)
        T = T.copy()
        T[:3, :3] = orthonormalize(T[:3, :3])
        return T, info

    def advance(self, source: tuple[Any, Any]) -> None:
        """Make a prepared source the target of the next registration."""
        self._target = source

    def residual(self, source: tuple[Any, Any], T_target_source: np.ndarray) -> float:
        """How well ``T_target_source`` aligns a prepared ``source`` with the target: the mean
        over the source's (downsampled) points of ``min(d, tau)^2``, with ``d`` the distance
        to the nearest target point and ``tau`` = ``max_correspondence_distance`` (a trimmed
        chamfer distance: each point counts at most tau^2, so overlap and accuracy are
        weighed on one scale, whichever registration produced ``T``)."""
        y = transform_points(T_target_source, self.backend.points(source[0]))
        tau2 = float(self.cfg.max_correspondence_distance) ** 2
        d2 = self.backend.nearest_sq_distances(self._target, y)
        return float(np.minimum(d2, tau2).mean())

    def _plausible(self, T: np.ndarray, guess: np.ndarray, info: dict[str, Any]) -> bool:
        if info["num_inliers"] < self.cfg.min_inliers or not is_se3(T, atol=1e-4):
            return False
        if self.cfg.max_correction is not None:
            correction = inverse(guess) @ T
            if np.linalg.norm(correction[:3, 3]) > self.cfg.max_correction:
                return False
        return True


class FrameToFrameICP(FrameToFrameEstimator):
    """ICP point-to-point / point-to-plane / GICP, scan ``k`` to scan ``k-1``.

    ``FrameToFrameICP(ClassicConfig(registration="GICP"), name="gicp")``; ``name`` is the
    method name of the method table (:data:`eliot_lo.odometry.registry.METHOD_TABLE`:
    ``icp_pt2pt``, ``icp_pt2pl``, ``gicp``), which pairs each name with its registration.
    """

    def __init__(self, cfg: ClassicConfig, *, name: str):
        super().__init__()
        self.cfg = cfg
        self.name = name
        self.deskew = cfg.deskew
        self._reg = PairRegistration(self.cfg)
        # deskew: the reference scan as read, its points' seconds, timestamp and motion rate
        self._ref: tuple[np.ndarray, np.ndarray, float | None, np.ndarray | None] | None = None

    @property
    def last_result(self) -> dict[str, Any]:
        return dict(self._reg.last_result)

    def gave_up(self) -> bool:
        return bool(self._reg.last_result.get("failed"))

    def deskew_scan(self, scan, timestamp, point_times):
        """The scan as read and its points' seconds (:meth:`point_seconds`): with deskew,
        :meth:`_pair` deskews both scans of each pair itself, by the motion it registers."""
        return scan, self.point_seconds(scan, timestamp, point_times)

    def _first(self, points, timestamp):
        if not self.deskew:
            self._reg.set_target(points)
            return
        self._ref = (*points, timestamp, None)
        self._reg.set_target(points[0])

    def _pair(self, points, timestamp, T_ref_guess):
        guess = T_ref_guess if self.cfg.initial_guess == "constant_velocity" else np.eye(4)
        if not self.deskew:
            return self._reg.align(points, guess)
        return self._deskewed_pair(points, timestamp, guess)

    def _deskewed_pair(self, points, timestamp, guess):
        """``T_ref_current`` with both scans of the pair deskewed into the sensor frames of
        their timestamps, at constant velocity between consecutive timestamps (the model of
        the simulator's ``--motion-distortion``): the current scan at the rate of the motion
        ``T_ref_current``, the reference at the mean of that rate and its own pair's (its
        sweep spans both). The motion is the guess, then each registration's result:
        ``1 + deskew_iterations`` registrations."""
        scan, seconds = points
        ref_scan, ref_seconds, ref_stamp, ref_rate = self._ref
        dt = timestamp - ref_stamp if timestamp is not None and ref_stamp is not None else None
        dt = dt if dt is not None and dt > 0 else KITTI_FRAME_PERIOD
        T = guess
        for _ in range(1 + self.cfg.deskew_iterations):
            rate = motion_rate(T, dt)
            ref = rate if ref_rate is None else (rate + ref_rate) / 2.0
            self._reg.set_target(deskew_at_rate(ref_scan, ref_seconds, ref, dt))
            source = self._reg.prepare_source(deskew_at_rate(scan, seconds, rate, dt))
            T, self._reg.last_result = self._reg.refine(source, T)
        self._reg.advance(source)
        self._ref = (scan, seconds, timestamp, motion_rate(T, dt))
        return T

    def _reset(self):
        super()._reset()
        self._reg.reset()
        self._ref = None

    def config(self) -> dict[str, Any]:
        return {"method": self.name, **self.cfg.model_dump()}


# --------------------------------------------------------------------------- KISS-ICP


class KissICPConfig(BaseModel):
    """Settings passed to ``kiss_icp.config.KISSConfig`` (defaults are KISS-ICP's own, except
    ``deskew``, off as for every method here, and the thread count, 1 here so every method
    gets the same CPU)."""

    model_config = ConfigDict(extra="forbid")

    max_range: float = Field(100.0, gt=0)
    min_range: float = Field(0.0, ge=0)
    deskew: bool = Field(False, description=DESKEW_HELP + "; KISS-ICP's own compensator")
    deskew_iterations: int = Field(
        1, ge=0, description="with deskew: registrations after the first, each with the scan deskewed again by "
        "the motion just registered",
    )
    voxel_size: float | None = Field(None, gt=0, description="None: max_range / 100 (KISS-ICP's rule)")
    max_points_per_voxel: int = Field(20, ge=1)
    max_num_iterations: int = Field(500, ge=1)
    convergence_criterion: float = Field(1e-4, gt=0)
    max_num_threads: int = Field(1, ge=0, description="0: all cores")
    initial_threshold: float = Field(2.0, gt=0)
    min_motion_th: float = Field(0.1, ge=0)
    fixed_threshold: float | None = None
    kitti_correction: bool = Field(
        False, description="apply KISS-ICP's 0.205 deg vertical-angle correction of real KITTI scans"
    )


def require_kiss_icp(method: str) -> None:
    """:class:`EliotError` naming ``method`` when the ``kiss-icp`` package is missing."""
    try:
        from kiss_icp.config import KISSConfig  # noqa: F401
        from kiss_icp.kiss_icp import KissICP  # noqa: F401
    except ImportError as exc:  # pragma: no cover - a baselines extra
        raise EliotError(f"method {method} needs the kiss-icp package (pip install 'eliot-lo[baselines]')") from exc


def kiss_icp_config(c: KissICPConfig):
    """The ``kiss_icp.config.KISSConfig`` of the settings ``c``."""
    from kiss_icp.config import KISSConfig
    from kiss_icp.config.config import AdaptiveThresholdConfig, DataConfig, MappingConfig, RegistrationConfig

    return KISSConfig(
        data=DataConfig(max_range=c.max_range, min_range=c.min_range, deskew=c.deskew),
        mapping=MappingConfig(
            voxel_size=c.voxel_size if c.voxel_size is not None else c.max_range / 100.0,
            max_points_per_voxel=c.max_points_per_voxel,
        ),
        registration=RegistrationConfig(
            max_num_iterations=c.max_num_iterations,
            convergence_criterion=c.convergence_criterion,
            max_num_threads=c.max_num_threads,
        ),
        adaptive_threshold=AdaptiveThresholdConfig(
            fixed_threshold=c.fixed_threshold,
            initial_threshold=c.initial_threshold,
            min_motion_th=c.min_motion_th,
        ),
    )


def kiss_icp_frame(c: KissICPConfig, points: np.ndarray) -> np.ndarray:
    """``xyz (N, 3)`` float64 of a validated scan, as ``KissICP.register_frame`` takes it
    under the settings ``c`` (KITTI correction)."""
    xyz = np.ascontiguousarray(points[:, :3], dtype=np.float64)
    if c.kitti_correction:
        from kiss_icp.pybind import kiss_icp_pybind

        xyz = np.asarray(kiss_icp_pybind._correct_kitti_scan(kiss_icp_pybind._Vector3dVector(xyz)))
    return xyz


def kiss_icp_align(kiss, source: np.ndarray, T_start: np.ndarray, sigma: float) -> np.ndarray:
    """``KissICP``'s registration of ``source`` (voxelized scan) against its local map from
    ``T_start`` with threshold ``sigma`` (correspondences within 3 sigma, kernel sigma), as
    ``KissICP.register_frame`` calls it -> ``T_world_scan`` (4, 4) float64."""
    return np.asarray(
        kiss.registration.align_points_to_map(
            points=source, voxel_map=kiss.local_map, initial_guess=T_start,
            max_correspondance_distance=3.0 * sigma, kernel=sigma,
        ),
        dtype=np.float64,
    )


def kiss_icp_update(kiss, frame_downsample: np.ndarray, T_start: np.ndarray, T_new: np.ndarray) -> None:
    """The update step of ``KissICP.register_frame`` after a scan registered from ``T_start``
    to ``T_new``: the adaptive threshold, the local map, the motion model (its own
    arithmetic, ``np.linalg.inv``)."""
    kiss.adaptive_threshold.update_model_deviation(np.linalg.inv(T_start) @ T_new)
    kiss.local_map.update(frame_downsample, T_new)
    kiss.last_delta = np.linalg.inv(kiss.last_pose) @ T_new
    kiss.last_pose = T_new


class KissICPEstimator(Estimator):
    """KISS-ICP (frame-to-local-map point-to-point ICP, adaptive threshold) via ``kiss-icp``.

    KISS-ICP keeps its own constant-velocity model (``last_pose @ last_delta``), which is
    the same one the base class predicts; on a skipped frame its ``last_pose`` is set to the
    carried-forward pose so both stay in step.

    With ``deskew``, each scan goes through KISS-ICP's own compensator
    (``Preprocessor.preprocess`` with the points' times, :meth:`deskew_scan`) and its own
    registration and map, step by step as ``KissICP.register_frame``, with two changes: the
    motion the compensator is given is ``last_delta`` for the first registration, then the
    motion that registration found (``1 + deskew_iterations`` registrations, the last one's
    pose kept), and the first scan, in the map before any motion was known, is deskewed
    again by the second scan's motion. KISS-ICP 1.3 deskews to the END of the sweep (time 1
    of its normalised times) and its ``last_pose`` is that of the sweep's end; the pose
    returned is that of the scan's timestamp, ``last_pose @ exp((s_ref - 1) log(delta))``
    (``s_ref``: the timestamp in the normalised times; ``delta``: the motion the scan was
    deskewed with), and the world is the first scan's timestamp frame, as for every method.
    """

    name = "kiss_icp"

    def __init__(self, cfg: KissICPConfig | None = None):
        super().__init__()
        self.cfg = cfg or KissICPConfig()
        self.deskew = self.cfg.deskew
        require_kiss_icp(self.name)
        self._kiss = self._build()
        self._end_ref = np.eye(4)  # T_end_ref of the last registered scan (KISS-ICP's compensator)
        self._T_ref0_end0 = np.eye(4)  # the first scan's sweep end in the world (its timestamp frame)
        self._first_scan: tuple[np.ndarray, np.ndarray, float] | None = None  # (xyz, times, s_ref) until redone

    def kiss_config(self):
        """The ``kiss_icp.config.KISSConfig`` built from :attr:`cfg` (:func:`kiss_icp_config`)."""
        return kiss_icp_config(self.cfg)

    def _build(self):
        from kiss_icp.kiss_icp import KissICP

        return KissICP(self.kiss_config())

    def deskew_scan(self, scan, timestamp, point_times):
        """The scan and its points' seconds (:meth:`point_seconds`; KISS-ICP normalises
        them to its sweep) for KISS-ICP's own compensator, in :meth:`_register`."""
        return scan, self.point_seconds(scan, timestamp, point_times)

    def _register(self, points, timestamp, T_world_pred):
        if not self.deskew:
            self._kiss.register_frame(kiss_icp_frame(self.cfg, points), np.zeros(0))
            return np.asarray(self._kiss.last_pose, dtype=np.float64).copy()
        scan, times = points
        kiss = self._kiss
        xyz = kiss_icp_frame(self.cfg, scan)
        if np.ptp(times) > 0:
            s_ref = (0.0 - float(times.min())) / float(np.ptp(times))  # the timestamp, in KISS-ICP's times
        else:  # one time for every point (a time field of zeros): the scan as it is, its own "end"
            times, s_ref = np.zeros(0), 1.0
        T_guess = kiss.last_pose @ kiss.last_delta
        sigma = float(kiss.adaptive_threshold.get_threshold())
        delta = np.asarray(kiss.last_delta, dtype=np.float64)
        T_new = T_guess
        for i in range(1 + self.cfg.deskew_iterations if self._poses else 1):
            if i > 0:
                delta = np.linalg.inv(kiss.last_pose) @ T_new
            if i > 0 and self._first_scan is not None:  # the first scan again, by this motion
                first = kiss.preprocessor.preprocess(*self._first_scan[:2], delta)
                kiss.local_map.clear()
                kiss.local_map.update(kiss.voxelize(first)[1], np.eye(4))
            source, frame_downsample = kiss.voxelize(kiss.preprocessor.preprocess(xyz, times, delta))
            T_new = kiss_icp_align(kiss, source, T_new, sigma)
        if not self._poses:
            self._first_scan = (xyz, times, s_ref)
        elif self._first_scan is not None:  # the world: the first scan's timestamp frame
            self._T_ref0_end0 = inverse(se3_exp((self._first_scan[2] - 1.0) * se3_log(delta)))
            self._first_scan = None
        kiss_icp_update(kiss, frame_downsample, T_guess, T_new)
        self._end_ref = se3_exp((s_ref - 1.0) * se3_log(delta))
        return self._T_ref0_end0 @ T_new @ self._end_ref

    def _on_skip(self, T_world_pred, timestamp):
        if self._poses:  # KISS-ICP's pose is its sweep end's, in its world
            self._kiss.last_pose = inverse(self._T_ref0_end0) @ T_world_pred @ inverse(self._end_ref)

    def _reset(self):
        self._kiss = self._build()
        self._end_ref = np.eye(4)
        self._T_ref0_end0 = np.eye(4)
        self._first_scan = None

    def config(self) -> dict[str, Any]:
        return {"method": self.name, **self.cfg.model_dump()}
