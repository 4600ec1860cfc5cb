"""Ray-casting backends over a triangle soup: Embree (default) and Open3D (optional).

A backend is built from triangles ``(F, 3, 3)`` float32 and answers
``cast(origins (R, 3), directions (R, 3), max_distance=None) -> (t (R,), prim (R,), normal (R, 3))``
with ``t = inf`` and ``prim = -1`` for a miss (and for hits beyond ``max_distance``); ``t``
is in units of the direction's length
(directions are unit vectors here) and ``normal`` is the unnormalised geometric normal.

* ``embree``: Intel Embree 2 through the ``embreex`` wheel (the binding trimesh's
  ``ray_pyembree`` uses), called directly to skip trimesh's per-call bookkeeping.
* ``open3d``: ``open3d.t.geometry.RaycastingScene`` (Embree 3 inside Open3D); used only when
  asked for, with a clear error when Open3D is not installed.
"""

from __future__ import annotations

import numpy as np

from eliot_lo.errors import EliotError

__all__ = ["BACKENDS", "RayCaster", "check_backend", "make_raycaster"]


class RayCaster:
    """Interface: a static triangle scene that answers closest-hit queries."""

    num_triangles: int = 0

    def cast(
        self, origins: np.ndarray, directions: np.ndarray, max_distance: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError


class _EmptyCaster(RayCaster):
    def cast(self, origins, directions, max_distance=None):
        n = len(origins)
        return np.full(n, np.inf, np.float32), np.full(n, -1, np.int32), np.zeros((n, 3), np.float32)


class EmbreeCaster(RayCaster):
    """Closest hits with Embree (``embreex``); one scene, one triangle mesh."""

    def __init__(self, triangles: np.ndarray):
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError:  # pragma: no cover - embreex is a dependency of the sim extra
            raise EliotError(
                "the embree ray-casting backend needs embreex (pip install 'eliot-lo[sim]')"
            ) from None
        self.num_triangles = len(triangles)
        self._scene = rtcore_scene.EmbreeScene()
        self._mesh = TriangleMesh(self._scene, np.ascontiguousarray(triangles, dtype=np.float32))

    def cast(self, origins, directions, max_distance=None):
        # a far limit lets Embree skip the geometry beyond it
        dists = None if max_distance is None else np.full(len(origins), max_distance, np.float32)
        res = self._scene.run(
            np.ascontiguousarray(origins, dtype=np.float32),
            np.ascontiguousarray(directions, dtype=np.float32),
            dists=dists,
            output=1,
        )
        prim = res["primID"]
        t = res["tfar"]
        t = np.where(prim >= 0, t, np.float32(np.inf))
        return t, prim, res["Ng"]


class Open3DCaster(RayCaster):
    """Closest hits with Open3D's ``RaycastingScene`` (optional dependency)."""

    def __init__(self, triangles: np.ndarray):
        try:
            import open3d as o3d
        except ImportError:
            raise EliotError(
                "the open3d ray-casting backend needs open3d (pip install 'eliot-lo[open3d]'); "
                "use backend 'embree'"
            ) from None
        self.num_triangles = len(triangles)
        tri = np.ascontiguousarray(triangles, dtype=np.float32).reshape(-1, 3)
        idx = np.arange(len(tri), dtype=np.uint32).reshape(-1, 3)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(tri), o3d.core.Tensor(idx))
        self._o3d = o3d

    def cast(self, origins, directions, max_distance=None):
        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        ans = self._scene.cast_rays(self._o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        miss = ~np.isfinite(t)
        if max_distance is not None:
            miss |= t > max_distance
            t = np.where(miss, np.float32(np.inf), t)
        prim = np.where(miss, -1, prim).astype(np.int32)
        return t.astype(np.float32), prim, ans["primitive_normals"].numpy()


BACKENDS = {"embree": EmbreeCaster, "open3d": Open3DCaster}


def check_backend(backend: str) -> None:
    """Raise :class:`EliotError` now when ``backend`` is unknown or its library is missing."""
    if backend not in BACKENDS:
        raise EliotError(f"unknown ray-casting backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    module = {"embree": "embreex", "open3d": "open3d"}[backend]
    try:
        __import__(module)
    except ImportError:
        extra = "sim" if backend == "embree" else "open3d"
        raise EliotError(
            f"the {backend} ray-casting backend needs {module} (pip install 'eliot-lo[{extra}]')"
        ) from None


def make_raycaster(triangles: np.ndarray, backend: str = "embree") -> RayCaster:
    """Build the scene of ``triangles`` ``(F, 3, 3)`` for ``backend`` (``embree``/``open3d``)."""
    if backend not in BACKENDS:
        raise EliotError(f"unknown ray-casting backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if len(triangles) == 0:
        return _EmptyCaster()
    return BACKENDS[backend](triangles)
