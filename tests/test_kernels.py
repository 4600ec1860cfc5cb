"""The compiled CPU kernels (numba) against the numpy twins they stand in for."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from eliot_lo.core import fit
from eliot_lo.core import geometry as G
from eliot_lo.model import kernels

needs_jit = pytest.mark.skipif(not kernels.enabled(), reason="needs numba (eliot-lo[fast])")


def _problems(rng, angles):
    """Two correspondence sets of 300 points each, moved by rotations of ``angles`` (rad)
    about random axes and a translation, with noise and some zero weights."""
    axes = rng.normal(size=(len(angles), 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    R = np.stack([G.axis_angle_to_matrix(a * ang) for a, ang in zip(axes, angles)])
    src = rng.normal(0, 10, (len(angles), 300, 3))
    dst = src @ np.swapaxes(R, 1, 2) + rng.normal(0, 2, (len(angles), 1, 3)) + rng.normal(0, 0.05, src.shape)
    w = rng.uniform(0, 1, (len(angles), 300))
    w[:, :40] = 0.0
    n = rng.normal(size=src.shape)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return src, dst, w, n


@needs_jit
@pytest.mark.parametrize("angles", [(0.02, 0.3), (3.0, 0.0)])
def test_compiled_pose_fits_equal_the_numpy_twins(rng, angles):
    src, dst, w, n = _problems(rng, angles)
    T, dq = kernels.weighted_horn(src, dst, w)
    T_np, dq_np = fit.weighted_horn(src, dst, w)
    np.testing.assert_allclose(T, T_np, atol=1e-12)
    np.testing.assert_allclose(dq, dq_np, atol=1e-12)
    assert (dq[:, 0] >= 0).all()
    # a step from off the fit's optimum (at it, the point-to-point gradient vanishes)
    T_off = G.make_se3(G.axis_angle_to_matrix(np.array([0.01, -0.02, 0.03])), np.array([0.2, -0.1, 0.05])) @ T_np
    for point_weight in (0.0, 0.05):
        got = kernels.point_to_plane_step(T_off, src, dst, n, w, point_weight)
        want = fit.point_to_plane_step(T_off, src, dst, n, w, point_weight)
        np.testing.assert_allclose(got, want, atol=1e-12)
        assert not np.allclose(want, T_off, atol=1e-4)  # a step that moves


@needs_jit
def test_compiled_ball_query_leaves_its_inputs_and_returns_int64(rng):
    pts = rng.uniform(-2, 2, (500, 3)).astype(np.float32)
    ctr = pts[:50].copy()
    before = pts.copy()
    got = kernels.ball_query_first(pts, ctr, 0.5, 16)
    assert got.dtype == np.int64 and got.shape == (50, 16) and np.array_equal(pts, before)
    assert (got[:, 0] <= np.arange(50)).all()  # a centre is a point: at worst its own index first


def test_the_network_falls_back_to_the_numpy_twins(monkeypatch, rng):
    """Without the kernels (no numba, or ELIOT_NO_JIT) the pose fits run on the numpy twins."""
    from eliot_lo.model.flow import horn_fit, point_to_plane_step

    monkeypatch.setattr(kernels, "enabled", lambda: False)
    monkeypatch.setattr(kernels, "weighted_horn", None)
    monkeypatch.setattr(kernels, "point_to_plane_step", None)
    src, dst, w, n = _problems(rng, (0.1,))
    with torch.no_grad():
        T, _ = horn_fit(*(torch.from_numpy(a) for a in (src, dst, w)))
        step = point_to_plane_step(T, *(torch.from_numpy(a) for a in (src, dst, n, w)), 0.05)
    T_np, _ = fit.weighted_horn(src, dst, w)
    np.testing.assert_array_equal(T.numpy(), T_np)
    np.testing.assert_array_equal(step.numpy(), fit.point_to_plane_step(T_np, src, dst, n, w, 0.05))


def test_eliot_no_jit_turns_the_kernels_off():
    code = "from eliot_lo.model import kernels; print(kernels.enabled())"
    env = dict(os.environ, ELIOT_NO_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@needs_jit
def test_compiled_normals_equal_the_torch_pca(rng, monkeypatch):
    from eliot_lo.model.flow import local_normals

    xyz = rng.normal(0, 5, (2, 600, 3))
    xyz[:, :300, 2] = 0.01 * rng.normal(size=(2, 300))  # a noisy plane, then a blob
    xyz = torch.from_numpy(xyz.astype(np.float32))
    centers = xyz[:, ::10]
    got = local_normals(xyz, centers)
    monkeypatch.setattr(kernels, "enabled", lambda: False)
    want = local_normals(xyz, centers)
    cos = (got[..., :3].double() * want[..., :3].double()).sum(-1).abs()
    assert (cos > 1 - 1e-6).all()  # the same normal up to its arbitrary sign
    torch.testing.assert_close(got[..., 3], want[..., 3], atol=1e-6, rtol=0)
    torch.testing.assert_close(got[..., :3].norm(dim=-1), torch.ones(2, 60), atol=1e-6, rtol=0)


def _both_paths(monkeypatch, f):
    """``f()`` with the compiled kernels, then with the array paths."""
    fast = f()
    with monkeypatch.context() as m:
        m.setattr(kernels, "enabled", lambda: False)
        slow = f()
    return fast, slow


@needs_jit
@pytest.mark.parametrize("cols", [3, 4])
@pytest.mark.parametrize("crop", [(None, None), (None, 6.0), (2.0, 6.0)])
def test_compiled_voxel_budget_equals_the_array_path(rng, monkeypatch, cols, crop):
    from eliot_lo.model.preprocess import prepare_scan

    pts = rng.uniform(-8, 8, (4000, cols)).astype(np.float32)
    pts[:200] = pts[200:400]  # copies: a cube keeps its first point
    pts[400:450, :3] = 0.0  # no-return markers
    d = rng.normal(size=(100, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    for k, r in enumerate((2.0, 6.0)):  # on the crop's bounds, and one float step either side
        for j, f in enumerate((1.0, 1.0 + 1e-7, 1.0 - 1e-7)):
            rows = slice(500 + 300 * k + 100 * j, 600 + 300 * k + 100 * j)
            pts[rows, :3] = (d * r * f).astype(np.float32)
    pts = pts[rng.permutation(len(pts))]
    for budget in (300, 20000):  # fewer cubes than the budget, and more
        fast, slow = _both_paths(monkeypatch, lambda: prepare_scan(
            pts, budget, min_range=crop[0], max_range=crop[1], finite=True, budget="voxel", voxel_size=0.5))
        np.testing.assert_array_equal(fast, slow)


@needs_jit
def test_compiled_voxel_budget_keeps_the_empty_scan_errors(monkeypatch):
    from eliot_lo.errors import EliotError
    from eliot_lo.model.preprocess import prepare_scan

    for pts, crop in ((np.zeros((50, 4), np.float32), (None, None)), (np.full((50, 4), 9.0, np.float32), (None, 5.0))):
        messages = []
        for enabled in (True, False):
            with monkeypatch.context() as m:
                m.setattr(kernels, "enabled", lambda e=enabled: e)
                with pytest.raises(EliotError) as err:
                    prepare_scan(pts, 10, max_range=crop[1], finite=True, budget="voxel")
                messages.append(str(err.value))
        assert messages[0] == messages[1]


@needs_jit
def test_warm_up_compiles_every_signature_a_stream_uses(rng):
    """An estimator's warm-up loads each kernel for the argument types the network passes:
    streaming frames afterwards adds no compiled signature (no loading in the first frame)."""
    from eliot_lo.model import _jit_kernels
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor, shipped_weights

    net = EliotPredictor(EliotConfig(weights=shipped_weights()))  # warms up
    names = [n for n in dir(_jit_kernels) if hasattr(getattr(_jit_kernels, n), "signatures")]
    before = {n: len(getattr(_jit_kernels, n).signatures) for n in names}
    assert before["flow_first_layer"] >= 1 and before["voxel_first"] >= 1
    ground = np.c_[rng.uniform(-25, 25, (20000, 2)), np.full(20000, -1.7)]
    walls = np.c_[rng.uniform(-25, 25, 6000), np.full(6000, 8.0), rng.uniform(-1.7, 3, 6000)]
    scan = np.c_[np.r_[ground, walls], np.zeros(26000)].astype(np.float32)
    feats = [net.encode([net.prepare(scan + np.array([0.3 * k, 0, 0, 0], np.float32))]) for k in range(2)]
    net.motion(*feats)
    assert {n: len(getattr(_jit_kernels, n).signatures) for n in names} == before


def test_unusable_numba_falls_back_to_the_array_paths_with_a_warning(monkeypatch):
    """numba present but unusable (its on-disk cache unwritable everywhere: a RuntimeError
    when the module is imported), or a kernel that fails to compile: a warning, and the
    array paths for the rest of the process."""
    import builtins

    real_import = builtins.__import__

    def failing_import(name, globals=None, locals=None, fromlist=(), level=0):
        if fromlist and "_jit_kernels" in fromlist:
            raise RuntimeError("cannot cache function 'ball_packed': no locator available")
        return real_import(name, globals, locals, fromlist, level)

    kernels._compiled.cache_clear()
    try:
        with monkeypatch.context() as m:
            m.setattr(builtins, "__import__", failing_import)
            with pytest.warns(RuntimeWarning, match="no locator available.*array paths"):
                assert not kernels.enabled()
    finally:
        kernels._compiled.cache_clear()
    if not kernels.enabled():
        return  # no numba here: the compile failure below cannot be staged

    def broken(*a, **k):
        raise RuntimeError("LLVM ERROR: out of memory")

    kernels.warm_up.cache_clear()
    try:
        with monkeypatch.context() as m:
            m.setattr(kernels, "ball_query_first", broken)
            with pytest.warns(RuntimeWarning, match="out of memory"):
                assert kernels.warm_up() is False
            assert not kernels.enabled()
    finally:
        kernels._failed.clear()
        kernels.warm_up.cache_clear()
    assert kernels.enabled()
