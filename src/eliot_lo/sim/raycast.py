"""Ray-casting backends over a triangle soup: Embree (default) and Open3D (optional).

A backend is built from triangles ``(F, 3, 3)`` float32 and answers
``cast(origins (R, 3), directions (R, 3), max_distance=None) -> (t (R,), prim (R,), normal (R, 3))``
with ``t = inf`` and ``prim = -1`` for a miss (and for hits beyond ``max_distance``); ``t``
is in units of the direction's length
(directions are unit vectors here) and ``normal`` is the unnormalised geometric normal.

* ``embree``: Intel Embree through the ``embreex`` wheel (the binding trimesh's
  ``ray_pyembree`` uses), called directly to skip trimesh's per-call bookkeeping. embreex
  casts one ray after the other with the GIL released, so a scan's rays are cast in
  ``threads`` contiguous chunks on a shared thread pool (:func:`default_threads`:
  :func:`eliot_lo.threads.raycast_threads`; chunks of at least :data:`MIN_RAYS_PER_THREAD` rays). Each ray's hit is
  computed alone, so the result is the same bytes for any number of threads.
  embreex copies a mesh into Embree one vertex coordinate at a time through Python
  indexing (~0.3 s for the 150k triangles of a street window, ten times Embree's BVH
  build); :class:`FastMesh` hands the same triangles to the same Embree library with one
  copy through ``ctypes`` (what embreex does, in C), then embreex casts as before: the hits
  are the same bytes (a test holds both paths equal). It is used only where it finds the
  library embreex loaded and embreex's scene object laid out as it expects (checked on
  every load); else embreex builds the mesh itself.
* ``open3d``: ``open3d.t.geometry.RaycastingScene`` (Embree 3 inside Open3D); used only when
  asked for, with a clear error when Open3D is not installed.
"""

from __future__ import annotations

import ctypes
import threading
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache
from pathlib import Path

import numpy as np

from eliot_lo import threads as cpu_threads
from eliot_lo.errors import EliotError

__all__ = [
    "BACKENDS",
    "MIN_RAYS_PER_THREAD",
    "RayCaster",
    "check_backend",
    "default_threads",
    "make_raycaster",
    "resolve_threads",
    "set_default_threads",
]

#: fewest rays a thread casts (below it a chunk's hand-off costs more than it saves)
MIN_RAYS_PER_THREAD = 4096
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()
_DEFAULT_THREADS: int | None = None  # set_default_threads; None: from the cores


def set_default_threads(threads: int | None) -> None:
    """Set the ray-casting threads of every later world that asks for none (as
    ``torch.set_num_threads``); ``None`` restores the default of :func:`default_threads`."""
    global _DEFAULT_THREADS
    _DEFAULT_THREADS = None if threads is None else resolve_threads(threads)


def resolve_threads(threads: int | None) -> int:
    """Ray-casting threads of ``threads`` by the rule of :func:`eliot_lo.threads.resolve`
    (``None``: :func:`default_threads`, ``0``: every usable core)."""
    return cpu_threads.resolve(threads, default_threads, what="threads")


def default_threads() -> int:
    """Ray-casting threads when none are asked for: :func:`set_default_threads`'s, else
    :func:`eliot_lo.threads.raycast_threads`."""
    return cpu_threads.raycast_threads() if _DEFAULT_THREADS is None else _DEFAULT_THREADS


def _pool(workers: int) -> ThreadPoolExecutor:
    """The shared casting pool, grown to at least ``workers`` threads."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL._max_workers < workers:
            old, _POOL = _POOL, ThreadPoolExecutor(max_workers=workers, thread_name_prefix="eliot-raycast")
            if old is not None:
                old.shutdown(wait=False)
        return _POOL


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


class FastMesh:
    """Attach a triangle soup to an embreex scene with one memory copy, via ``ctypes`` into
    the Embree 4 library that embreex itself loaded (``embreex.libs``).

    It does what embreex's ``TriangleMesh`` does (a triangle geometry with a float3 vertex
    buffer of three vertices per triangle and a uint3 index buffer ``0, 1, 2, ...``,
    committed and attached to the scene), without its per-coordinate Python indexing.
    :meth:`load` returns ``None`` (and embreex builds meshes itself) unless the library is
    found, is Embree 4, and an ``EmbreeScene`` holds its ``RTCScene`` handle right before its
    public ``is_committed`` field (probed on a fresh scene).
    """

    _TRIANGLE, _INDEX, _VERTEX = 0, 0, 1  # RTC_GEOMETRY_TYPE_TRIANGLE, RTC_BUFFER_TYPE_*
    _FLOAT3, _UINT3 = 0x9003, 0x5003  # RTC_FORMAT_*

    def __init__(self, lib: ctypes.CDLL, handle_offset: int):
        self.lib = lib
        self.handle_offset = handle_offset

    @staticmethod
    @lru_cache(maxsize=1)
    def load() -> FastMesh | None:
        try:
            import embreex
            from embreex import rtcore_scene

            found = sorted((Path(embreex.__file__).parent.parent / "embreex.libs").glob("libembree4*.so*"))
            if not found:
                return None
            lib = ctypes.CDLL(str(found[0]))  # the copy embreex loaded: dlopen returns it
            vp = ctypes.c_void_p
            for name, res, args in (
                ("rtcGetSceneDevice", vp, [vp]), ("rtcReleaseDevice", None, [vp]),
                ("rtcGetDeviceProperty", ctypes.c_ssize_t, [vp, ctypes.c_int]),
                ("rtcGetDeviceError", ctypes.c_int, [vp]),
                ("rtcNewGeometry", vp, [vp, ctypes.c_int]),
                ("rtcSetNewGeometryBuffer", vp, [vp, ctypes.c_int, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t,
                                                 ctypes.c_size_t]),
                ("rtcCommitGeometry", None, [vp]), ("rtcReleaseGeometry", None, [vp]),
                ("rtcAttachGeometry", ctypes.c_uint, [vp, vp]),
            ):  # fmt: skip
                fn = getattr(lib, name)
                fn.restype, fn.argtypes = res, args
            probe = rtcore_scene.EmbreeScene()
            for offset in (24, 32):  # is_committed after PyObject_HEAD + the handle (+ a vtable)
                probe.is_committed = 0x5EED
                hit = ctypes.c_int.from_address(id(probe) + offset).value == 0x5EED
                probe.is_committed = 0
                if hit and ctypes.c_int.from_address(id(probe) + offset).value == 0:
                    fast = FastMesh(lib, offset - ctypes.sizeof(ctypes.c_void_p))
                    device = lib.rtcGetSceneDevice(fast.handle(probe))
                    major = lib.rtcGetDeviceProperty(device, 1) if device else 0  # VERSION_MAJOR
                    if device:
                        lib.rtcReleaseDevice(device)
                    return fast if major == 4 else None
            return None
        except Exception:  # pragma: no cover - any surprise: embreex builds the meshes
            return None

    def handle(self, scene) -> int:
        """The ``RTCScene`` of an embreex ``EmbreeScene``."""
        return ctypes.c_void_p.from_address(id(scene) + self.handle_offset).value

    def attach(self, scene, triangles: np.ndarray) -> None:
        """Add ``triangles`` ``(F, 3, 3)`` to the (not yet committed) embreex ``scene``."""
        lib = self.lib
        verts = np.ascontiguousarray(triangles, dtype=np.float32).reshape(-1, 3)
        nt = len(verts) // 3
        index = np.arange(3 * nt, dtype=np.uint32)
        handle = self.handle(scene)
        device = lib.rtcGetSceneDevice(handle)
        try:
            geom = lib.rtcNewGeometry(device, self._TRIANGLE)
            dst = lib.rtcSetNewGeometryBuffer(geom, self._VERTEX, 0, self._FLOAT3, 12, 3 * nt)
            ctypes.memmove(dst, verts.ctypes.data, verts.nbytes)
            dst = lib.rtcSetNewGeometryBuffer(geom, self._INDEX, 0, self._UINT3, 12, nt)
            ctypes.memmove(dst, index.ctypes.data, index.nbytes)
            lib.rtcCommitGeometry(geom)
            lib.rtcAttachGeometry(handle, geom)
            lib.rtcReleaseGeometry(geom)
            code = lib.rtcGetDeviceError(device)
        finally:
            lib.rtcReleaseDevice(device)
        if code:  # pragma: no cover - Embree refused the mesh
            raise EliotError(f"Embree could not build the ray-casting mesh (error {code})")


#: build meshes with :class:`FastMesh` where it loads (tests set it False to compare paths)
USE_FAST_MESH = True


class EmbreeCaster(RayCaster):
    """Closest hits with Embree (``embreex``); one scene, one triangle mesh."""

    def __init__(self, triangles: np.ndarray, threads: int = 1):
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError:  # pragma: no cover - embreex is a dependency of the sim extra
            raise EliotError(
                "the embree ray-casting backend needs embreex (pip install 'eliot-lo[sim]')"
            ) from None
        self.num_triangles = len(triangles)
        self.threads = max(1, int(threads))
        self._scene = rtcore_scene.EmbreeScene()
        fast = FastMesh.load() if USE_FAST_MESH else None
        if fast is not None:
            fast.attach(self._scene, triangles)
        else:
            self._mesh = TriangleMesh(self._scene, np.ascontiguousarray(triangles, dtype=np.float32))
        # embreex builds the BVH on its first query: build it now, so that the chunks of a
        # later cast never race to do it
        self._run(np.zeros((1, 3), np.float32), np.array([[0.0, 0.0, 1.0]], np.float32), None)

    def _run(self, origins: np.ndarray, directions: np.ndarray, dists: np.ndarray | None):
        res = self._scene.run(origins, directions, dists=dists, output=1)
        return res["tfar"], res["primID"], res["Ng"]

    def cast(self, origins, directions, max_distance=None):
        origins = np.ascontiguousarray(origins, dtype=np.float32)
        directions = np.ascontiguousarray(directions, dtype=np.float32)
        n = len(origins)
        # a far limit lets Embree skip the geometry beyond it
        dists = None if max_distance is None else np.full(n, max_distance, np.float32)
        chunks = min(self.threads, n // MIN_RAYS_PER_THREAD)
        if chunks <= 1:
            t, prim, normal = self._run(origins, directions, dists)
        else:
            cuts = np.linspace(0, n, chunks + 1).astype(int)
            jobs = [
                _pool(chunks).submit(self._run, origins[a:b], directions[a:b], None if dists is None else dists[a:b])
                for a, b in zip(cuts[:-1], cuts[1:])
            ]
            parts = [job.result() for job in jobs]
            t, prim, normal = (np.concatenate(col) for col in zip(*parts))
        t = np.where(prim >= 0, t, np.float32(np.inf))
        return t, prim, normal


class Open3DCaster(RayCaster):
    """Closest hits with Open3D's ``RaycastingScene`` (optional dependency)."""

    def __init__(self, triangles: np.ndarray, threads: int = 1):  # Open3D picks its own threads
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


def make_raycaster(triangles: np.ndarray, backend: str = "embree", threads: int | None = None) -> RayCaster:
    """Build the scene of ``triangles`` ``(F, 3, 3)`` for ``backend`` (``embree``/``open3d``),
    casting on ``threads`` threads (default :func:`default_threads`)."""
    if backend not in BACKENDS:
        raise EliotError(f"unknown ray-casting backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if len(triangles) == 0:
        return _EmptyCaster()
    return BACKENDS[backend](triangles, resolve_threads(threads))
