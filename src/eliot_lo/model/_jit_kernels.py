"""The numba kernels of :mod:`eliot_lo.model.kernels` (imported by it only where numba is
installed; see its docstring for what each computes and its contract). Module-level
functions, so that numba's on-disk cache holds them across processes."""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def ball_first(pts: np.ndarray, ctr: np.ndarray, r2: np.float32, k: int) -> np.ndarray:
    n, m = pts.shape[0], ctr.shape[0]
    out = np.empty((m, k), np.int64)
    px, py, pz = pts[:, 0].copy(), pts[:, 1].copy(), pts[:, 2].copy()
    d2 = np.empty(n, np.float32)
    for i in range(m):
        cx, cy, cz = ctr[i, 0], ctr[i, 1], ctr[i, 2]
        for j in range(n):
            dx, dy, dz = px[j] - cx, py[j] - cy, pz[j] - cz
            d2[j] = (dx * dx + dy * dy) + dz * dz
        hits = 0
        for j in range(n):
            if d2[j] < r2:
                out[i, hits] = j
                hits += 1
                if hits == k:
                    break
        first = out[i, 0] if hits > 0 else 0
        for a in range(hits, k):
            out[i, a] = first
    return out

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
    """The unit eigenvector of the largest eigenvalue of a symmetric matrix, by cyclic Jacobi
    rotations (Golub & Van Loan, Alg. 8.5.3) until the off-diagonal part is below 1e-15 of
    the matrix's norm: ``np.linalg.eigh``'s vector up to rounding and sign."""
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
    best = 0
    for k in range(1, n):
        if A[k, k] > A[best, best]:
            best = k
    return V[:, best].copy()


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
