"""The numba kernels of :mod:`eliot_lo.model.kernels` (imported by it only where numba is
installed; see its docstring for what each computes and its contract). Module-level
functions, so that numba's on-disk cache holds them across processes."""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` of small 2-D arrays as plain loops (numba's ``@`` links BLAS, which costs
    seconds of compilation for a few dozen multiplications)."""
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            for j in range(b.shape[1]):
                out[i, j] += a[i, k] * b[k, j]
    return out


@numba.njit(cache=True, nogil=True)
def top_eigenvector(N: np.ndarray) -> np.ndarray:
    """The unit eigenvector of the largest eigenvalue of a symmetric matrix:
    ``np.linalg.eigh``'s vector up to rounding and sign."""
    vals, vecs = jacobi_eigh(N)
    return vecs[:, np.argmax(vals)].copy()


@numba.njit(cache=True, nogil=True)
def jacobi_eigh(N: np.ndarray):
    """Eigenvalues (unsorted) and unit eigenvectors (columns) of a symmetric matrix, by cyclic
    Jacobi rotations (Golub & Van Loan, Alg. 8.5.3) until the off-diagonal part is below
    1e-15 of the matrix's norm."""
    n = N.shape[0]
    A = N.copy()
    V = np.eye(n)
    scale = np.sqrt(np.sum(A * A))
    for _ in range(50):
        off = 0.0
        for p in range(n):
            for q in range(p + 1, n):
                off += A[p, q] * A[p, q]
        if np.sqrt(2.0 * off) <= 1e-15 * scale:
            break
        for p in range(n):
            for q in range(p + 1, n):
                if A[p, q] == 0.0:
                    continue
                tau = (A[q, q] - A[p, p]) / (2.0 * A[p, q])
                t = (1.0 if tau >= 0 else -1.0) / (abs(tau) + np.sqrt(1.0 + tau * tau))
                c = 1.0 / np.sqrt(1.0 + t * t)
                s = t * c
                for k in range(n):  # A <- J^T A J, V <- V J
                    akp, akq = A[k, p], A[k, q]
                    A[k, p], A[k, q] = c * akp - s * akq, s * akp + c * akq
                for k in range(n):
                    apk, aqk = A[p, k], A[q, k]
                    A[p, k], A[q, k] = c * apk - s * aqk, s * apk + c * aqk
                for k in range(n):
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p], V[k, q] = c * vkp - s * vkq, s * vkp + c * vkq
    return np.diag(A).copy(), V


@numba.njit(cache=True, nogil=True)
def solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` for a symmetric positive definite ``A``, by its Cholesky factor."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            v = A[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    y = np.empty(n)
    for i in range(n):
        v = b[i]
        for k in range(i):
            v -= L[i, k] * y[k]
        y[i] = v / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, n):
            v -= L[k, i] * x[k]
        x[i] = v / L[i, i]
    return x


@numba.njit(cache=True, nogil=True)
def quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return R

@numba.njit(cache=True, nogil=True)
def dual_quat(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    out = np.empty(8)
    out[:4] = q
    out[4] = 0.5 * (-t[0] * x - t[1] * y - t[2] * z)
    out[5] = 0.5 * (t[0] * w + t[1] * z - t[2] * y)
    out[6] = 0.5 * (-t[0] * z + t[1] * w + t[2] * x)
    out[7] = 0.5 * (t[0] * y - t[1] * x + t[2] * w)
    return out

@numba.njit(cache=True, nogil=True)
def horn(src, dst, w, eps, horn_map):
    B, M = src.shape[0], src.shape[1]
    T = np.zeros((B, 4, 4))
    dq = np.empty((B, 8))
    for b in range(B):
        sw = 0.0
        for i in range(M):
            sw += w[b, i]
        sw = max(sw, eps)
        cs, cd = np.zeros(3), np.zeros(3)
        for i in range(M):
            wn = w[b, i] / sw
            for a in range(3):
                cs[a] += wn * src[b, i, a]
                cd[a] += wn * dst[b, i, a]
        S = np.zeros(9)
        for i in range(M):
            wn = w[b, i] / sw
            for a in range(3):
                u = (src[b, i, a] - cs[a]) * wn
                for c in range(3):
                    S[3 * a + c] += u * (dst[b, i, c] - cd[c])
        q = top_eigenvector(matmul(S.reshape(1, 9), horn_map).reshape(4, 4))
        if q[0] < 0:
            q = -q
        R = quat_matrix(q)
        t = cd - matmul(R, cs.reshape(3, 1))[:, 0]
        T[b, :3, :3] = R
        T[b, :3, 3] = t
        T[b, 3, 3] = 1.0
        dq[b] = dual_quat(q, t)
    return T, dq

@numba.njit(cache=True, nogil=True)
def plane_step(T, src, dst, n, w, point_weight):
    B, M = src.shape[0], src.shape[1]
    out = T.copy()
    for b in range(B):
        R, t = T[b, :3, :3].copy(), T[b, :3, 3].copy()
        sw = 0.0
        for i in range(M):
            sw += w[b, i]
        sw = max(sw, 1e-12)
        A, g = np.zeros((6, 6)), np.zeros(6)
        wy, yy, cr, rr = np.zeros(3), np.zeros((3, 3)), np.zeros(3), np.zeros(3)
        wsum = 0.0
        J, y, r = np.empty(6), np.empty(3), np.empty(3)
        for i in range(M):
            for a in range(3):
                y[a] = (R[a, 0] * src[b, i, 0] + R[a, 1] * src[b, i, 1] + R[a, 2] * src[b, i, 2]) + t[a]
                r[a] = y[a] - dst[b, i, a]
            wn = w[b, i] / sw
            nx, ny, nz = n[b, i, 0], n[b, i, 1], n[b, i, 2]
            J[0], J[1], J[2] = y[1] * nz - y[2] * ny, y[2] * nx - y[0] * nz, y[0] * ny - y[1] * nx
            J[3], J[4], J[5] = nx, ny, nz
            nr = nx * r[0] + ny * r[1] + nz * r[2]
            for a in range(6):
                ja = wn * J[a]
                g[a] += ja * nr
                for c in range(6):
                    A[a, c] += ja * J[c]
            if point_weight > 0:
                wsum += wn
                for a in range(3):
                    wy[a] += wn * y[a]
                    rr[a] += wn * r[a]
                    for c in range(3):
                        yy[a, c] += wn * y[a] * y[c]
                cr[0] += wn * (y[1] * r[2] - y[2] * r[1])
                cr[1] += wn * (y[2] * r[0] - y[0] * r[2])
                cr[2] += wn * (y[0] * r[1] - y[1] * r[0])
        if point_weight > 0:
            tr = yy[0, 0] + yy[1, 1] + yy[2, 2]
            Sy = np.array([[0.0, -wy[2], wy[1]], [wy[2], 0.0, -wy[0]], [-wy[1], wy[0], 0.0]])
            for a in range(3):
                for c in range(3):
                    A[a, c] += point_weight * ((tr if a == c else 0.0) - yy[a, c])
                    A[a, 3 + c] += point_weight * Sy[a, c]
                    A[3 + a, c] += point_weight * -Sy[a, c]
                A[3 + a, 3 + a] += point_weight * wsum
                g[a] += point_weight * cr[a]
                g[3 + a] += point_weight * rr[a]
        damp = 1e-9 * max(A[0, 0] + A[1, 1] + A[2, 2] + A[3, 3] + A[4, 4] + A[5, 5], 1e-12)
        for a in range(6):
            A[a, a] += damp
        xi = -solve_spd(A, g)
        theta = np.sqrt(xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2])
        k = xi[:3] / (1.0 if theta < 1e-12 else theta)
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        Rd = np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * matmul(K, K)
        out[b, :3, :3] = matmul(Rd, R)
        out[b, :3, 3] = matmul(Rd, t.reshape(3, 1))[:, 0] + xi[3:]
    return out


@numba.njit(cache=True, nogil=True)
def ball_packed(pts, ctr, r2, k):
    """The ball query of centres ``ctr (M, 3)`` in points ``pts (N, 3)`` (float32): per
    centre the float32 squared distances to every point (a loop the compiler vectorises),
    then the first ``k`` below ``r2`` in index order -> ``(counts (M,), cand (R,), offsets
    (R, 3))``, the hits of centre 0 first, then those of centre 1, ..., and ``offsets =
    pts[cand] - ctr[centre]`` in float32."""
    n, m = pts.shape[0], ctr.shape[0]
    counts = np.zeros(m, np.int64)
    cand = np.empty(m * k, np.int64)
    offs = np.empty((m * k, 3), np.float32)
    px, py, pz = pts[:, 0].copy(), pts[:, 1].copy(), pts[:, 2].copy()
    d2 = np.empty(n, np.float32)
    total = 0
    for i in range(m):
        cx, cy, cz = ctr[i, 0], ctr[i, 1], ctr[i, 2]
        for j in range(n):
            dx, dy, dz = px[j] - cx, py[j] - cy, pz[j] - cz
            d2[j] = (dx * dx + dy * dy) + dz * dz
        hits = 0
        for j in range(n):
            if d2[j] < r2:
                cand[total] = j
                offs[total, 0], offs[total, 1], offs[total, 2] = px[j] - cx, py[j] - cy, pz[j] - cz
                total += 1
                hits += 1
                if hits == k:
                    break
        counts[i] = hits
    return counts, cand[:total].copy(), offs[:total].copy()


@numba.njit(cache=True, nogil=True)
def flow_first_layer(gpx, fpx, cand, counts):
    """``relu(gpx[cand_r] + fpx[i_r])`` ``(R, H)`` float32 for the packed hits (``i_r``: the
    centre of hit ``r``, from ``counts``)."""
    R, H = cand.shape[0], gpx.shape[1]
    out = np.empty((R, H), np.float32)
    r = 0
    for i in range(counts.shape[0]):
        for _ in range(counts[i]):
            j = cand[r]
            for h in range(H):
                v = gpx[j, h] + fpx[i, h]
                out[r, h] = v if v > 0 else np.float32(0.0)
            r += 1
    return out


@numba.njit(cache=True, nogil=True)
def segment_max(x, counts):
    """Per centre, the channel-wise max of its packed rows of ``x >= 0`` ``(R, H)`` -> ``(M, H)``
    float32, 0 for a centre without rows."""
    H = x.shape[1]
    out = np.zeros((counts.shape[0], H), np.float32)
    r = 0
    for i in range(counts.shape[0]):
        out_i = out[i]
        for _ in range(counts[i]):
            x_r = x[r]
            for h in range(H):
                out_i[h] = max(out_i[h], x_r[h])
            r += 1
    return out


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract", "nsz"})
def score_soft_match(x, counts, se, w, bias, offs, p):
    """The flow embedding's soft match on packed rows: score ``s_r = w . relu(x_r + se_i) +
    bias`` per hit, the softmax of a centre's scores, and ``q_hat_i = p_i + sum_r a_r
    offs_r`` ``(M, 3)`` float32 (``p_i`` for a centre without hits). The sums may be
    reassociated (vectorised), as a BLAS dot product is: equal to the torch path up to
    float32 rounding, not to the bit."""
    M, H = counts.shape[0], x.shape[1]
    q_hat = np.empty((M, 3), np.float32)
    s = np.empty(x.shape[0], np.float32)
    r0 = 0
    for i in range(M):
        c = counts[i]
        q_hat[i, 0], q_hat[i, 1], q_hat[i, 2] = p[i, 0], p[i, 1], p[i, 2]
        if c == 0:
            continue
        top = np.float32(-np.inf)
        se_i = se[i]
        for r in range(r0, r0 + c):
            x_r = x[r]
            acc = np.float32(0.0)
            for h in range(H):
                acc += w[h] * max(x_r[h] + se_i[h], np.float32(0.0))
            s[r] = acc + bias
            if s[r] > top:
                top = s[r]
        total = np.float32(0.0)
        for r in range(r0, r0 + c):
            s[r] = np.exp(s[r] - top)
            total += s[r]
        ox, oy, oz = np.float32(0.0), np.float32(0.0), np.float32(0.0)
        for r in range(r0, r0 + c):
            a = s[r] / total
            ox += a * offs[r, 0]
            oy += a * offs[r, 1]
            oz += a * offs[r, 2]
        q_hat[i, 0], q_hat[i, 1], q_hat[i, 2] = ox + p[i, 0], oy + p[i, 1], oz + p[i, 2]
        r0 += c
    return q_hat


@numba.njit(cache=True, nogil=True)
def pca_normals(xyz, idx):
    """Per centre, the PCA of its neighbours ``xyz[idx[i]]`` (float64): the unit eigenvector
    of the smallest eigenvalue and the planarity ``(l2 - l1) / max(l3, 1e-12)`` -> ``(M, 4)``
    float64 (the sign of a normal is arbitrary, as LAPACK's)."""
    M, k = idx.shape
    out = np.empty((M, 4))
    cov = np.empty((3, 3))
    for i in range(M):
        mean = np.zeros(3)
        for j in range(k):
            for a in range(3):
                mean[a] += np.float64(xyz[idx[i, j], a])
        mean /= k
        cov[:] = 0.0
        for j in range(k):
            d0 = np.float64(xyz[idx[i, j], 0]) - mean[0]
            d1 = np.float64(xyz[idx[i, j], 1]) - mean[1]
            d2 = np.float64(xyz[idx[i, j], 2]) - mean[2]
            cov[0, 0] += d0 * d0
            cov[0, 1] += d0 * d1
            cov[0, 2] += d0 * d2
            cov[1, 1] += d1 * d1
            cov[1, 2] += d1 * d2
            cov[2, 2] += d2 * d2
        cov[1, 0], cov[2, 0], cov[2, 1] = cov[0, 1], cov[0, 2], cov[1, 2]
        cov /= k
        vals, vecs = jacobi_eigh(cov)
        order = np.argsort(vals)
        l1, l2, l3 = vals[order[0]], vals[order[1]], vals[order[2]]
        out[i, :3] = vecs[:, order[0]]
        out[i, 3] = (l2 - l1) / max(l3, 1e-12)
    return out


@numba.njit(cache=True, nogil=True)
def voxel_first(xyz, lo2, hi2, use_lo, use_hi, voxel_size):
    """The voxel budget's first pass over a scan ``xyz (N, 3)`` float32 in one loop: the
    squared range ``(x*x + y*y) + z*z`` (float32) against ``lo2`` / ``hi2`` (where
    ``use_lo`` / ``use_hi``), points at the origin (squared range 0) left out, and the
    first point of each cube ``floor(xyz / voxel_size)`` (float64) in the input's order, by
    an open-addressing hash table -> ``(rows, keys, n_in_range)``: the rows of those first
    points in the order first seen, their cubes' keys packed as
    :func:`eliot_lo.core.geometry.voxel_keys` packs them, and how many points the crop kept."""
    n = xyz.shape[0]
    cap = 1
    while cap < 2 * n:
        cap *= 2
    table = np.full(cap, -1, np.int64)
    rows = np.empty(n, np.int64)
    keys = np.empty(n, np.int64)
    found = 0
    in_range = 0
    off = np.int64(1 << 20)
    for i in range(n):
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        r2 = (x * x + y * y) + z * z
        if (use_lo and r2 < lo2) or (use_hi and r2 > hi2):
            continue
        in_range += 1
        if r2 == 0:
            continue
        cx = np.int64(np.floor(np.float64(x) / voxel_size)) + off
        cy = np.int64(np.floor(np.float64(y) / voxel_size)) + off
        cz = np.int64(np.floor(np.float64(z) / voxel_size)) + off
        key = (cx << 42) | (cy << 21) | cz
        h = np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)
        slot = np.int64(h >> np.uint64(40)) & (cap - 1)
        while True:
            k = table[slot]
            if k == -1:
                table[slot] = key
                rows[found] = i
                keys[found] = key
                found += 1
                break
            if k == key:
                break
            slot = (slot + 1) & (cap - 1)
    return rows[:found].copy(), keys[:found].copy(), in_range
