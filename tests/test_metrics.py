"""The KITTI devkit metric on the real ground truth with analytically known errors; ATE, RPE."""

from __future__ import annotations

import json
import math
import shutil
import subprocess

import numpy as np
import pytest

from eliot_lo.core import geometry as g
from eliot_lo.core import metrics as m
from eliot_lo.errors import EliotError
from eliot_lo.io.kitti import read_poses, write_poses

LENGTHS = m.KITTI_LENGTHS


@pytest.fixture(scope="module")
def gt(kitti_gt_root):
    """Real KITTI ground truth (camera frame) of a few sequences, loaded once."""
    return {s: read_poses(kitti_gt_root / "poses" / f"{s}.txt") for s in ("00", "04", "07")}


def devkit_segments_reference(poses: np.ndarray) -> list[tuple[int, int, float]]:
    """Independent plain-Python re-implementation of the devkit's segment selection.

    Distances accumulated in float32 one frame at a time, then a linear scan per (first,
    length) exactly as ``lastFrameFromSegmentLength``. Returns (first, last, length) rows.
    """
    f32 = np.float32
    dist = [f32(0.0)]
    for i in range(1, len(poses)):
        dx = f32(poses[i - 1, 0, 3] - poses[i, 0, 3])
        dy = f32(poses[i - 1, 1, 3] - poses[i, 1, 3])
        dz = f32(poses[i - 1, 2, 3] - poses[i, 2, 3])
        dist.append(f32(dist[-1] + f32(np.sqrt(f32(f32(dx * dx + dy * dy) + dz * dz)))))
    dist_f = [float(d) for d in dist]  # exact float32 values as Python floats
    rows = []
    for first in range(0, len(poses), 10):
        i = first
        for L in LENGTHS:
            thr = float(f32(dist[first] + f32(L)))
            while i < len(dist_f) and not dist_f[i] > thr:
                i += 1
            if i == len(dist_f):
                break
            rows.append((first, i, L))
    return rows


# --------------------------------------------------------------------------- devkit steps


def test_distances_are_float32_like_the_devkit(gt):
    P = gt["00"]
    dist = m.trajectory_distances(P)
    assert dist.dtype == np.float32
    f32 = np.float32
    acc = f32(0.0)
    for i in range(1, len(P)):
        d = (P[i - 1, :3, 3] - P[i, :3, 3]).astype(f32)
        acc = f32(acc + np.sqrt(f32(f32(d[0] * d[0] + d[1] * d[1]) + d[2] * d[2])))
    assert dist[-1] == acc  # bit-identical
    dist64 = m.trajectory_distances(P, single_precision=False)
    assert dist64.dtype == np.float64 and dist64[-1] != float(dist[-1])
    np.testing.assert_allclose(dist64[-1], 3724.187, atol=0.01)  # sequence 00 is ~3.7 km


@pytest.mark.parametrize(("seq", "expected"), [("00", 3283), ("04", 43), ("07", 317)])
def test_segment_counts_match_independent_devkit_loop(gt, seq, expected):
    errs = m.kitti_sequence_errors(gt[seq], gt[seq])
    ref = devkit_segments_reference(gt[seq])
    assert errs.num_segments == len(ref) == expected
    np.testing.assert_array_equal(errs.first_frame, [r[0] for r in ref])
    np.testing.assert_array_equal(errs.last_frame, [r[1] for r in ref])
    np.testing.assert_array_equal(errs.length, [r[2] for r in ref])


def test_straight_line_speed_and_scale_are_exact():
    # 1 m per frame along camera z: dist[i] == i exactly, so the 100 m segment starting at
    # frame f ends at f + 101 (first distance > 100) and speed = 100 / (0.1 * 102).
    n = 300
    P = g.make_se3(t=np.column_stack([np.zeros(n), np.zeros(n), np.arange(n, dtype=float)]))
    est = P.copy()
    est[:, :3, 3] *= 1.01
    errs = m.kitti_sequence_errors(P, est)
    seg = errs.length == 100.0
    np.testing.assert_array_equal(errs.last_frame[seg] - errs.first_frame[seg], 101)
    np.testing.assert_allclose(errs.speed[seg], 100.0 / (0.1 * 102), rtol=1e-7)
    # |t(E)| = 0.01 * chord = 0.01 * 101 m  ->  t_err = 1.01 % of the 100 m length
    np.testing.assert_allclose(errs.t_err[seg], 0.01 * 101 / 100, rtol=1e-6)
    assert np.all(errs.r_err == 0.0)
    # by-length curve: 100 m and 200 m bins exist (starts 0..190 and 0..90)
    curve = errs.by_length()
    np.testing.assert_array_equal(curve.x, [100.0, 200.0])
    np.testing.assert_array_equal(curve.count, [20, 10])


# --------------------------------------------------------------------------- analytic errors


def test_gt_against_itself_is_zero(gt):
    for P in gt.values():
        errs = m.kitti_sequence_errors(P, P)
        assert errs.num_segments > 0
        assert errs.t_rel < 1e-10 and errs.r_rel == 0.0
        assert m.ate_rmse(P, P) == 0.0
        assert m.rpe(P, P).trans_rmse < 1e-12


def test_constant_scale_error(gt):
    """est positions = 1.01 * gt positions (every translation increment 1 % too long).

    Then pose_delta_result = [R_d, 1.01 u] with pose_delta_gt = [R_d, u], u = R_f^T (t_l - t_f),
    so pose_error = [I, -0.01 R_d^T u]: t_err = 0.01 |t_l - t_f| / len exactly, r_err = 0.
    On a straight drive the chord equals the path length and t_rel is 1 %; on curved
    segments the devkit's t_rel is smaller (chord < path).
    """
    for seq, P in gt.items():
        est = P.copy()
        est[:, :3, 3] *= 1.01
        errs = m.kitti_sequence_errors(P, est)
        chord = np.linalg.norm(P[errs.last_frame, :3, 3] - P[errs.first_frame, :3, 3], axis=1)
        np.testing.assert_allclose(errs.t_err, 0.01 * chord / errs.length, rtol=2e-6)
        np.testing.assert_allclose(errs.r_err, 0.0, atol=1e-9)
        expected_t_rel = 100 * np.mean(0.01 * chord / errs.length)
        np.testing.assert_allclose(errs.t_rel, expected_t_rel, rtol=1e-5)
    # sequence 04 is an almost straight drive: t_rel is the 1 % plus the <= 1 frame overshoot
    est = gt["04"].copy()
    est[:, :3, 3] *= 1.01
    assert 1.0 <= m.kitti_sequence_errors(gt["04"], est).t_rel < 1.01


def test_constant_yaw_bias_world_frame_is_exact(gt):
    """est_k = Ry(k b) G_k: a yaw drift of b rad per frame about the vertical (camera y).

    pose_delta_result = inv(G_f) Ry((l - f) b) G_l, so pose_error = inv(G_l) Ry(-(l - f) b) G_l,
    a conjugate of Ry(-(l - f) b): its angle is exactly (l - f) b, and r_err = (l - f) b / len.
    """
    b = 2e-3  # rad per frame; segments span 63..1138 frames, so angles of 0.13..2.3 rad
    for seq, P in gt.items():
        k = np.arange(len(P))
        est = g.make_se3(g.rot_y(k * b)) @ P
        errs = m.kitti_sequence_errors(P, est)
        n = errs.last_frame - errs.first_frame
        assert np.max(n * b) < 2.5  # angles stay away from pi, where acos loses precision
        expected = n * b / errs.length
        # float32 acos: |d angle| <~ 2e-7 / sin(angle)
        tol = 2e-7 / np.sin(n * b) / errs.length + 1e-6 * expected
        assert np.all(np.abs(errs.r_err - expected) <= tol)
        # the mean is summed in float32 like the devkit's getStats: ~1e-5 relative over 3283 terms
        np.testing.assert_allclose(errs.r_rel, np.mean(expected) * 18000 / np.pi, rtol=2e-5)


def test_constant_yaw_bias_body_frame_is_about_n_b(gt):
    """A per-frame odometry yaw bias in the body frame: T_k_kp1_est = T_k_kp1 Ry(b).

    The rotations of a planar drive commute, so the segment error angle is n b up to the
    small roll/pitch of the real ground truth.
    """
    b = 2e-4
    P = gt["00"]
    est = g.accumulate(g.relative_motions(P) @ g.make_se3(g.rot_y(b)))
    errs = m.kitti_sequence_errors(P, est)
    n = errs.last_frame - errs.first_frame
    np.testing.assert_allclose(errs.r_err, n * b / errs.length, rtol=0.02)
    np.testing.assert_allclose(errs.r_rel, np.mean(n * b / errs.length) * 18000 / np.pi, rtol=0.005)


def test_pooled_mean_weights_by_segment_count(gt):
    long_gt, short_gt = gt["00"], gt["04"]  # 3283 vs 43 segments
    long_est, short_est = long_gt.copy(), short_gt.copy()
    long_est[:, :3, 3] *= 1.01
    short_est[:, :3, 3] *= 1.10
    rep = m.kitti_evaluate({"04": (short_gt, short_est), "00": (long_gt, long_est)})
    assert list(rep.sequences) == ["00", "04"]  # devkit order
    a, b = rep.sequences["00"].errors, rep.sequences["04"].errors
    assert (a.num_segments, b.num_segments, rep.pooled.num_segments) == (3283, 43, 3326)
    weighted = (a.num_segments * a.t_rel + b.num_segments * b.t_rel) / (a.num_segments + b.num_segments)
    np.testing.assert_allclose(rep.pooled.t_rel, weighted, rtol=1e-5)
    assert abs(rep.pooled.t_rel - 0.5 * (a.t_rel + b.t_rel)) > 1.0  # not the mean of sequences
    np.testing.assert_array_equal(rep.pooled.first_frame[: a.num_segments], a.first_frame)


def test_merged_reports_pool_like_one_evaluation(gt):
    """The benchmark pools the pipeline's own per-sequence reports instead of evaluating
    again: the merge equals one kitti_evaluate of all the sequences."""
    long_gt, short_gt = gt["00"][:900], gt["04"]
    long_est, short_est = long_gt.copy(), short_gt.copy()
    long_est[:, :3, 3] *= 1.01
    short_est[:, :3, 3] *= 1.10
    whole = m.kitti_evaluate({"04": (short_gt, short_est), "00": (long_gt, long_est)}, align="se3")
    parts = [m.kitti_evaluate({"04": (short_gt, short_est)}, align="se3"),
             m.kitti_evaluate({"00": (long_gt, long_est)}, align="se3")]
    merged = m.merge_reports(parts)
    assert merged.to_dict() == whole.to_dict() and list(merged.sequences) == ["00", "04"]
    with pytest.raises(EliotError, match="two reports"):
        m.merge_reports([parts[0], parts[0]])
    with pytest.raises(EliotError, match="settings"):
        m.merge_reports([parts[0], m.kitti_evaluate({"00": (long_gt, long_est)})])


def test_lidar_trajectories_are_scored_in_the_devkit_frame(gt):
    from eliot_lo.io.kitti import camera_to_lidar, devkit_frame, kitti_evaluate_lidar

    P = gt["07"][:400]
    est = P.copy()
    est[:, :3, 3] *= 1.02
    Tr = g.make_se3(g.rot_x(-np.pi / 2) @ g.rot_z(-np.pi / 2), [0.1, -0.05, -0.3])  # a LiDAR-to-camera Tr
    lidar_gt, lidar_est = camera_to_lidar(P, Tr), camera_to_lidar(est, Tr)
    np.testing.assert_allclose(devkit_frame(lidar_gt, Tr), P, atol=1e-9)
    np.testing.assert_array_equal(devkit_frame(lidar_gt, None), lidar_gt)
    got = kitti_evaluate_lidar({"07": (lidar_gt, lidar_est, Tr)}).sequences["07"]
    want = m.kitti_evaluate({"07": (P, est)}).sequences["07"]
    assert got.t_rel == pytest.approx(want.t_rel, rel=1e-6) and got.r_rel == pytest.approx(want.r_rel, abs=1e-9)


def test_short_sequence_has_no_segments():
    n = 51  # 50 m
    P = g.make_se3(t=np.column_stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)]))
    errs = m.kitti_sequence_errors(P, P)
    assert errs.num_segments == 0
    assert math.isnan(errs.t_rel) and math.isnan(errs.r_rel)
    assert errs.to_dict() == {"t_rel": None, "r_rel": None, "segments": 0}
    assert errs.by_length().x.size == 0 and errs.by_speed().x.size == 0
    rep = m.kitti_evaluate({"00": (P, P)})
    d = json.loads(json.dumps(rep.to_dict(), allow_nan=False))
    assert d["pooled"] == {"t_rel": None, "r_rel": None, "segments": 0}
    assert d["sequences"]["00"]["ate_rmse"] == 0.0
    # a single pose and no pose at all
    assert m.kitti_sequence_errors(P[:1], P[:1]).num_segments == 0
    assert m.kitti_sequence_errors(P[:0], P[:0]).num_segments == 0


def test_length_mismatch_raises():
    P = g.make_se3(t=np.zeros((5, 3)))
    with pytest.raises(EliotError, match="estimate has 4 poses, ground truth has 5"):
        m.kitti_sequence_errors(P, P[:4])
    with pytest.raises(EliotError, match="sequence 03: estimate has 4 poses"):
        m.kitti_evaluate({"03": (P, P[:4])})


def test_speed_curve_bins_like_devkit(gt):
    est = gt["00"].copy()
    est[:, :3, 3] *= 1.02
    errs = m.kitti_sequence_errors(gt["00"], est)
    curve = errs.by_speed()
    for s, t, n in zip(curve.x, curve.t_rel, curve.count):
        mask = np.abs(errs.speed - np.float32(s)) < 2.0
        assert n == mask.sum() >= 3
        np.testing.assert_allclose(t, 100 * errs.t_err[mask].astype(float).mean(), rtol=1e-5)
    assert set(curve.x) <= set(m.KITTI_SPEEDS)
    by_len = errs.by_length()
    assert by_len.count.sum() == errs.num_segments  # every segment is in its length bin


# --------------------------------------------------------------------------- ATE / RPE


def test_ate_alignment(gt, rng):
    P = gt["07"]
    T = g.make_se3(g.axis_angle_to_matrix([0.1, -0.3, 0.7]), [5.0, -2.0, 1.0])
    est = T @ P
    assert m.ate_rmse(P, est) > 1.0
    assert m.ate_rmse(P, est, align="se3") < 1e-9
    scaled = est.copy()
    scaled[:, :3, 3] *= 0.5
    assert m.ate_rmse(P, scaled, align="se3") > 1.0
    assert m.ate_rmse(P, scaled, align="sim3") < 1e-9
    # noise of sigma per axis gives ATE ~ sigma * sqrt(3)
    noisy = P.copy()
    noisy[:, :3, 3] += rng.normal(scale=0.1, size=(len(P), 3))
    np.testing.assert_allclose(m.ate_rmse(P, noisy), 0.1 * math.sqrt(3), rtol=0.05)
    with pytest.raises(EliotError, match="unknown alignment"):
        m.ate_rmse(P, P, align="affine")


def test_rpe_known_offset(gt):
    P = gt["07"].copy()
    P[:, :3, :3] = g.orthonormalize(P[:, :3, :3])  # the file's rotations are orthonormal to ~1e-6
    offset = g.make_se3(g.rot_z(np.radians(0.5)), [0.1, 0.0, 0.0])
    est = g.accumulate(g.relative_motions(P) @ offset)
    r = m.rpe(P, est)
    np.testing.assert_allclose(r.trans, 0.1, atol=1e-9)
    np.testing.assert_allclose(r.rot, 0.5, atol=1e-9)
    assert len(r.trans) == len(P) - 1


def test_report_to_dict_is_json(gt):
    est = gt["04"].copy()
    est[:, :3, 3] *= 1.01
    rep = m.kitti_evaluate({"04": (gt["04"], est)}, align="sim3")
    d = json.loads(json.dumps(rep.to_dict(), allow_nan=False))
    s = d["sequences"]["04"]
    assert set(s) >= {"t_rel", "r_rel", "segments", "ate_rmse", "rpe"}
    assert s["segments"] == 43 and s["ate_rmse"] < 1e-6
    assert d["pooled"]["segments"] == 43
    np.testing.assert_allclose(d["pooled"]["t_rel"], s["t_rel"])
    assert d["units"] == {"t_rel": "%", "r_rel": "deg/100m", "ate_rmse": "m"}
    assert d["settings"]["ate_align"] == "sim3"


# --------------------------------------------------------------------------- C++ cross-check

# A C++ program with the numeric types and loops of the devkit's evaluate_odometry.cpp
# (double poses from %lf, float path lengths and errors, Gauss-Jordan 4x4 inverse in
# double, float sums for the means). Written for this test from the devkit's logic.
_DEVKIT_CPP = r"""
#include <cstdio>
#include <cmath>
#include <vector>
#include <algorithm>
using namespace std;
struct M { double v[4][4]; };
static M eye() { M m; for (int i = 0; i < 4; i++) for (int j = 0; j < 4; j++) m.v[i][j] = (i == j); return m; }
static M mul(const M& a, const M& b) {
  M c; for (int i = 0; i < 4; i++) for (int j = 0; j < 4; j++) {
    double s = 0; for (int k = 0; k < 4; k++) s += a.v[i][k] * b.v[k][j]; c.v[i][j] = s; }
  return c; }
static M inv(M a) {
  M b = eye();
  for (int c = 0; c < 4; c++) {
    int p = c; for (int r = c + 1; r < 4; r++) if (fabs(a.v[r][c]) > fabs(a.v[p][c])) p = r;
    for (int j = 0; j < 4; j++) { swap(a.v[c][j], a.v[p][j]); swap(b.v[c][j], b.v[p][j]); }
    double d = a.v[c][c]; for (int j = 0; j < 4; j++) { a.v[c][j] /= d; b.v[c][j] /= d; }
    for (int r = 0; r < 4; r++) if (r != c) { double f = a.v[r][c];
      for (int j = 0; j < 4; j++) { a.v[r][j] -= f * a.v[c][j]; b.v[r][j] -= f * b.v[c][j]; } } }
  return b; }
static vector<M> load(const char* fn) {
  vector<M> P; FILE* fp = fopen(fn, "r");
  while (!feof(fp)) { M m = eye();
    if (fscanf(fp, "%lf %lf %lf %lf %lf %lf %lf %lf %lf %lf %lf %lf", &m.v[0][0], &m.v[0][1], &m.v[0][2],
               &m.v[0][3], &m.v[1][0], &m.v[1][1], &m.v[1][2], &m.v[1][3], &m.v[2][0], &m.v[2][1],
               &m.v[2][2], &m.v[2][3]) == 12) P.push_back(m); }
  fclose(fp); return P; }
int main(int argc, char** argv) {
  float lengths[] = {100, 200, 300, 400, 500, 600, 700, 800};
  vector<M> g = load(argv[1]), r = load(argv[2]);
  vector<float> dist; dist.push_back(0);
  for (size_t i = 1; i < g.size(); i++) {
    float dx = g[i-1].v[0][3] - g[i].v[0][3], dy = g[i-1].v[1][3] - g[i].v[1][3], dz = g[i-1].v[2][3] - g[i].v[2][3];
    dist.push_back(dist[i-1] + sqrt(dx*dx + dy*dy + dz*dz)); }
  float ts = 0, rs = 0; int n = 0;
  for (int f = 0; f < (int)g.size(); f += 10) for (int i = 0; i < 8; i++) {
    float len = lengths[i]; int last = -1;
    for (int k = f; k < (int)dist.size(); k++) if (dist[k] > dist[f] + len) { last = k; break; }
    if (last == -1) continue;
    M E = mul(inv(mul(inv(r[f]), r[last])), mul(inv(g[f]), g[last]));
    float a = E.v[0][0], b = E.v[1][1], c = E.v[2][2]; float d = 0.5*(a+b+c-1.0);
    float re = acos(max(min(d, 1.0f), -1.0f));
    float x = E.v[0][3], y = E.v[1][3], z = E.v[2][3]; float te = sqrt(x*x + y*y + z*z);
    float nf = (float)(last - f + 1); float sp = len / (0.1*nf);
    printf("%d %d %.9g %.9g %.9g %.9g\n", f, last, len, re/len, te/len, sp);
    ts += te/len; rs += re/len; n++; }
  printf("%d %.9g %.9g\n", n, ts/(float)n, rs/(float)n);
}
"""


@pytest.fixture(scope="module")
def devkit_binary(tmp_path_factory):
    cxx = shutil.which("g++") or shutil.which("clang++")
    if cxx is None:
        pytest.skip("no C++ compiler for the devkit cross-check")
    d = tmp_path_factory.mktemp("devkit")
    (d / "ev.cpp").write_text(_DEVKIT_CPP)
    # -ffp-contract=off: no fused multiply-add (x86-64 g++ has none at this -march anyway)
    subprocess.run([cxx, "-O2", "-ffp-contract=off", "-o", str(d / "ev"), str(d / "ev.cpp")], check=True, timeout=120)
    return d / "ev"


def test_matches_cpp_program_with_devkit_types(kitti_gt_root, devkit_binary, tmp_path):
    rng = np.random.default_rng(7)
    same = total = 0
    for seq in ("00", "01", "02", "03", "04", "05", "06", "07", "08", "09", "10"):
        gt_file = kitti_gt_root / "poses" / f"{seq}.txt"
        G = read_poses(gt_file)
        rel = g.relative_motions(G)
        rel[:, :3, 3] *= 1.01
        est = g.accumulate(rel @ g.make_se3(g.rot_y(1e-4)), G[0])
        est[:, :3, :] += rng.normal(scale=1e-3, size=(len(G), 3, 4))  # not even orthonormal
        est_file = write_poses(tmp_path / f"{seq}.txt", est)
        cmd = [str(devkit_binary), str(gt_file), str(est_file)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=60)
        lines = out.stdout.splitlines()
        ref = np.array([[float(v) for v in line.split()] for line in lines[:-1]])
        n, t_mean, r_mean = lines[-1].split()
        errs = m.kitti_sequence_errors(G, read_poses(est_file))
        assert errs.num_segments == int(n) == len(ref)
        np.testing.assert_array_equal(errs.first_frame, ref[:, 0])
        np.testing.assert_array_equal(errs.last_frame, ref[:, 1])
        np.testing.assert_array_equal(errs.length, ref[:, 2].astype(np.float32))
        np.testing.assert_array_equal(errs.speed, ref[:, 5].astype(np.float32))
        # The errors come from E computed in double, then rounded to float: a different 4x4
        # inverse (numpy's LU vs Gauss-Jordan) moves E by ~1e-16, which flips the float
        # rounding of an error in rare cases. Nearly all are bit-identical, none is off by
        # more than one float ulp.
        for ours, theirs in ((errs.r_err, ref[:, 3]), (errs.t_err, ref[:, 4])):
            theirs = theirs.astype(np.float32)
            np.testing.assert_array_max_ulp(ours, theirs, maxulp=1)
            same += int(np.sum(ours == theirs))
            total += len(ours)
        np.testing.assert_allclose(errs.t_err_mean, float(t_mean), rtol=1e-6)
        np.testing.assert_allclose(errs.r_err_mean, float(r_mean), rtol=1e-6)
    assert same / total > 0.999


def test_invalid_poses_raise():
    P = g.make_se3(t=np.zeros((4, 3)))
    bad = P.copy()
    bad[2, 0, 3] = np.nan
    with pytest.raises(EliotError, match="estimated pose 2 is not finite"):
        m.kitti_sequence_errors(P, bad)
    bad = P.copy()
    bad[1, :3, :3] = 0.0
    with pytest.raises(EliotError, match="estimated pose 1 is singular"):
        m.kitti_sequence_errors(P, bad)


def _evo_rpe(G: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """evo's RPE (``metrics.RPE.rpe_base``, ``translation_part`` / ``rotation_angle_deg``),
    written out with evo's own building blocks: ``lie.se3_inverse`` and
    ``lie.so3_log_angle`` = scipy ``Rotation.from_matrix(R).as_rotvec()`` norm."""
    from scipy.spatial.transform import Rotation

    def se3_inverse(T):
        out = np.eye(4)
        out[:3, :3] = T[:3, :3].T
        out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
        return out

    trans, rot = [], []
    for i in range(len(G) - 1):
        Q_rel = se3_inverse(G[i]) @ G[i + 1]
        P_rel = se3_inverse(P[i]) @ P[i + 1]
        E = se3_inverse(Q_rel) @ P_rel
        trans.append(np.linalg.norm(E[:3, 3]))
        rot.append(np.degrees(np.linalg.norm(Rotation.from_matrix(E[:3, :3]).as_rotvec())))
    return np.array(trans), np.array(rot)


def test_rpe_matches_evo_on_perturbed_kitti_text_files(gt, tmp_path, rng):
    """KITTI ground truth 07 (300 frames, as read from its text file: rotations orthonormal
    to ~1e-6 only) against an estimate with 0.02 deg / 5 mm of noise a frame, itself
    written to and read back from a KITTI text file (6 significant digits, like evo's input)."""
    G = gt["07"][:300]
    steps = g.relative_motions(G)
    noise = np.stack([
        g.make_se3(g.axis_angle_to_matrix(rng.normal(size=3) * np.radians(0.02 / math.sqrt(3))), rng.normal(scale=0.003, size=3))
        for _ in range(len(steps))
    ])
    est = g.accumulate(steps @ noise)
    write_poses(tmp_path / "est.txt", est)
    lines = [" ".join(f"{float(v):.6e}" for v in line.split()) for line in (tmp_path / "est.txt").read_text().splitlines()]
    (tmp_path / "est.txt").write_text("\n".join(lines) + "\n")
    P = read_poses(tmp_path / "est.txt")
    trans, rot = _evo_rpe(G, P)
    r = m.rpe(G, P)
    np.testing.assert_allclose(r.trans, trans, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(r.rot, rot, rtol=1e-7, atol=1e-10)
    assert r.rot_rmse == pytest.approx(float(np.sqrt(np.mean(rot**2))), rel=1e-9)
    # the devkit's acos of the trace of the raw E reads far more (the trace is off by ~1e-6)
    E = np.linalg.inv(np.linalg.inv(G[:-1]) @ G[1:]) @ (np.linalg.inv(P[:-1]) @ P[1:])
    raw = np.degrees(g.rotation_angle(E))
    assert abs(np.sqrt(np.mean(raw**2)) / r.rot_rmse - 1.0) > 0.01


def test_so3_log_angle_small_and_large_angles():
    for angle in (1e-7, 1e-4, 0.3, 3.0):
        R = g.axis_angle_to_matrix(np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81]) * angle)
        assert m.so3_log_angle(R) == pytest.approx(angle, rel=1e-9)
        assert m.so3_log_angle(1.000001 * R) == pytest.approx(angle, rel=1e-9)  # projected first
