"""Compiled time loop of the differential IK (:meth:`TaskSpaceMapper.map`), numba.

:func:`track` runs all T steps of all K roll-outs of the lean loop
(``TaskSpaceMapper._track_lean``) in one call. Per roll-out and step it evaluates, with the
equations of :mod:`torchdmp.robot.serial_chain` and :mod:`torchdmp.robot.kinematics`,

    M_i(q_i) = A_i + sin q_i (A_i [a_i]_x) + (1 - cos q_i) (A_i (a_i a_i^T - I))
    P_i = M_1 ... M_i,   T_ee = P_n T_tool,   z_i = R(P_i) a_i,
    J_i = [z_i x (p_ee - p_i) ; z_i]
    e_p = x_des - x(q),  e_o = vec(R) G,  v = [e_p ; k_o e_o] / dt
    lambda^2 = lambda_0^2, or lambda_0^2 + lambda_s^2 (1 - min(s_min^2 / eps^2, 1)) when the
        Cholesky factorisation of J J^T - eps^2 I fails (s_min <= eps)
    z  = k_n (q_rest - q) + k_l (clip(q, lo + w, hi - w) - q)
    qd = z + J^T (J J^T + lambda^2 I)^-1 (v - J z)
    q <- clip(q + qd dt, lo, hi)

The prefix products are taken one after the other (the numpy chain doubles), J J^T + lambda^2 I
(symmetric positive definite) is solved by a Cholesky factorisation (numpy: LU), and s_min^2,
the smallest eigenvalue of J J^T, comes from cyclic Jacobi rotations (numpy: LAPACK's
``eigvalsh``). The numbers therefore agree with the numpy loop to round-off, not bit for bit
(tests/robot/test_ik_jit.py: ~1e-15 rad over thousands of steps, clip flags identical).
Where the loop is itself chaotic (targets beyond reach, most joints clipped: the numpy loop
moves by radians when a target moves by 1e-15 m) the two part ways like any two orders of
summation. Each roll-out is computed on its own, so a row of the batch is bit for bit what the
same roll-out gives alone, as in the numpy loop.

Every function here is None when numba is not in use (:mod:`torchdmp._jit`).
"""

from __future__ import annotations

import math

import numpy as np

from torchdmp._jit import kernel

__all__ = [
    "affine_product",
    "chain_frames",
    "cholesky",
    "cholesky_solve",
    "end_poses",
    "min_eigenvalue",
    "track",
]

#: Jacobi sweeps stop once the off-diagonal sum of squares is below this fraction of the
#: matrix's squared Frobenius norm (the convergence is quadratic: a sweep or two later it is 0)
_JACOBI_TOL = 1e-36
_JACOBI_SWEEPS = 50


@kernel()
def cholesky(a: np.ndarray, low: np.ndarray) -> bool:
    """Cholesky factor of the symmetric (m, m) ``a`` (its lower triangle is read) into the
    lower triangle of ``low``; False (``low`` left partly written) when a pivot is not
    positive, i.e. ``a`` is not positive definite (LAPACK ``potrf``'s test)."""
    m = a.shape[0]
    for j in range(m):
        d = a[j, j]
        for p in range(j):
            d -= low[j, p] * low[j, p]
        if not d > 0.0:  # also NaN
            return False
        d = math.sqrt(d)
        low[j, j] = d
        for i in range(j + 1, m):
            s = a[i, j]
            for p in range(j):
                s -= low[i, p] * low[j, p]
            low[i, j] = s / d
    return True


@kernel()
def cholesky_solve(low: np.ndarray, b: np.ndarray, x: np.ndarray) -> None:
    """x = (L L^T)^-1 b for the lower-triangular factor ``low`` (m, m); b, x (m,)."""
    m = low.shape[0]
    for i in range(m):  # L y = b
        s = b[i]
        for p in range(i):
            s -= low[i, p] * x[p]
        x[i] = s / low[i, i]
    for i in range(m - 1, -1, -1):  # L^T x = y
        s = x[i]
        for p in range(i + 1, m):
            s -= low[p, i] * x[p]
        x[i] = s / low[i, i]


@kernel()
def min_eigenvalue(a: np.ndarray, work: np.ndarray) -> float:
    """Smallest eigenvalue of the symmetric (m, m) ``a`` by cyclic Jacobi rotations
    (``work``: (m, m) scratch). Each rotation W <- P^T W P with P the plane rotation by c, s
    (t = s / c the smaller root of t^2 + 2 theta t - 1 = 0, theta = (w_qq - w_pp) / (2 w_pq))
    zeroes w_pq; the diagonal converges to the eigenvalues, to about machine precision times
    |a| (as LAPACK's ``eigvalsh``)."""
    m = a.shape[0]
    frob2 = 0.0
    for i in range(m):
        for j in range(m):
            work[i, j] = a[i, j]
            frob2 += a[i, j] * a[i, j]
    for _ in range(_JACOBI_SWEEPS):
        off = 0.0
        for p in range(m - 1):
            for q in range(p + 1, m):
                off += work[p, q] * work[p, q]
        if not off > _JACOBI_TOL * frob2:  # also NaN: give up
            break
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = work[p, q]
                if apq == 0.0:
                    continue
                theta = (work[q, q] - work[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + math.hypot(theta, 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(m):  # W P: columns p and q
                    wkp, wkq = work[k, p], work[k, q]
                    work[k, p] = c * wkp - s * wkq
                    work[k, q] = s * wkp + c * wkq
                for k in range(m):  # P^T (W P): rows p and q
                    wpk, wqk = work[p, k], work[q, k]
                    work[p, k] = c * wpk - s * wqk
                    work[q, k] = s * wpk + c * wqk
                work[p, q] = 0.0
                work[q, p] = 0.0
    low = work[0, 0]
    for i in range(1, m):
        low = min(low, work[i, i])
    return low


@kernel()
def chain_frames(
    q: np.ndarray,
    offsets: np.ndarray,
    a_sin: np.ndarray,
    a_cos: np.ndarray,
    tool: np.ndarray,
    frames: np.ndarray,
    m_i: np.ndarray,
    end: np.ndarray,
) -> None:
    """Forward kinematics of one configuration q (n,) into ``frames`` (n, 3, 4), the joint
    frames P_i = M_1 ... M_i, and ``end`` (3, 4), T_ee = P_n T_tool (last rows (0 0 0 1)
    implied); ``m_i`` (3, 4) is scratch. Constants as in :func:`track`."""
    n = q.shape[0]
    for i in range(n):
        s = math.sin(q[i])
        c1 = 1.0 - math.cos(q[i])
        for r in range(3):
            for c in range(4):
                m_i[r, c] = offsets[i, r, c] + s * a_sin[i, r, c] + c1 * a_cos[i, r, c]
        if i == 0:
            for r in range(3):
                for c in range(4):
                    frames[0, r, c] = m_i[r, c]
        else:
            affine_product(frames[i - 1], m_i, frames[i])
    affine_product(frames[n - 1], tool, end)


@kernel()
def affine_product(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a b for rigid transforms stored as their top (3, 4) rows (the last row (0 0 0 1)
    implied; ``b`` may also be a full (4, 4))."""
    for r in range(3):
        for c in range(4):
            acc = a[r, 0] * b[0, c] + a[r, 1] * b[1, c] + a[r, 2] * b[2, c]
            if c == 3:
                acc += a[r, 3]
            out[r, c] = acc


@kernel()
def end_poses(
    q: np.ndarray,
    offsets: np.ndarray,
    a_sin: np.ndarray,
    a_cos: np.ndarray,
    tool: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
) -> None:
    """End-frame positions ``position`` (N, 3) and rotations ``rotation`` (N, 3, 3) of the
    configurations q (N, n): :meth:`~torchdmp.robot.serial_chain.SerialChain.forward`
    compiled (prefix products in order; round-off apart)."""
    n = q.shape[1]
    frames = np.empty((n, 3, 4))
    m_i = np.empty((3, 4))
    end = np.empty((3, 4))
    for k in range(q.shape[0]):
        chain_frames(q[k], offsets, a_sin, a_cos, tool, frames, m_i, end)
        for r in range(3):
            position[k, r] = end[r, 3]
            for c in range(3):
                rotation[k, r, c] = end[r, c]


@kernel()
def track(
    q_start: np.ndarray,
    goal: np.ndarray,
    offsets: np.ndarray,
    a_sin: np.ndarray,
    a_cos: np.ndarray,
    tool: np.ndarray,
    axes: np.ndarray,
    z_axes: bool,
    orientation_map: np.ndarray,
    rest: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    zone_lower: np.ndarray,
    zone_upper: np.ndarray,
    zones_disjoint: bool,
    dt: float,
    orientation_gain: float,
    null_gain: float,
    limit_gain: float,
    damping2: float,
    singular_damping2: float,
    threshold2: float,
    qs: np.ndarray,
    unclipped: np.ndarray,
    singular: np.ndarray,
) -> None:
    """The whole tracking loop (module docstring) for K roll-outs of T steps, in place.

    Args:
        q_start: (K, n) joints at t = 0.
        goal: (K, T, 3) grasp-site target of each step.
        offsets, a_sin, a_cos: (n, 4, 4) A_i, A_i [a_i]_x and A_i (a_i a_i^T - I) of the
            :class:`~torchdmp.robot.serial_chain.SerialChain`; tool: (4, 4) T_tool.
        axes: (n, 3) joint axes a_i; z_axes: every a_i is e_z (z_i is P_i's third column).
        orientation_map: (9, 3) G (e_o = vec(R) G); rest, lower, upper, zone_lower,
            zone_upper: (n,) q_rest, lo, hi, lo + w, hi - w; zones_disjoint: lo + w <= hi - w
            for every joint (else the push is max(0, lo + w - q) - max(0, q - (hi - w))).
        dt, orientation_gain, null_gain, limit_gain: dt, k_o, k_n, k_l.
        damping2, singular_damping2, threshold2: lambda_0^2, lambda_s^2, eps^2.
        qs: (K, T + 1, n) out: q_0 ... q_T (clipped).
        unclipped: (K, T + 1, n) out: q_0 and q_t + qd_t dt before the clip.
        singular: (K, T) bool out: step t took the singular damping (s_min <= eps).
    """
    n_rollouts, n_steps = goal.shape[0], goal.shape[1]
    n = q_start.shape[1]
    frames = np.empty((n, 3, 4))  # P_i, last row (0 0 0 1) implied
    m_i = np.empty((3, 4))
    end = np.empty((3, 4))
    jac = np.empty((6, n))
    z_vec = np.empty(3)
    jjt = np.empty((6, 6))
    shifted = np.empty((6, 6))
    low = np.empty((6, 6))
    work = np.empty((6, 6))
    v = np.empty(6)
    rhs = np.empty(6)
    sol = np.empty(6)
    z = np.empty(n)
    for k in range(n_rollouts):
        for j in range(n):
            qs[k, 0, j] = q_start[k, j]
            unclipped[k, 0, j] = q_start[k, j]
        for t in range(n_steps):
            q = qs[k, t]
            # ---- forward kinematics: M_i(q_i), prefix products P_i, T_ee
            chain_frames(q, offsets, a_sin, a_cos, tool, frames, m_i, end)
            # ---- geometric Jacobian J_i = [z_i x (p_ee - p_i) ; z_i]
            for i in range(n):
                if z_axes:
                    for r in range(3):
                        z_vec[r] = frames[i, r, 2]
                else:
                    for r in range(3):
                        z_vec[r] = (
                            frames[i, r, 0] * axes[i, 0]
                            + frames[i, r, 1] * axes[i, 1]
                            + frames[i, r, 2] * axes[i, 2]
                        )
                d0 = end[0, 3] - frames[i, 0, 3]
                d1 = end[1, 3] - frames[i, 1, 3]
                d2 = end[2, 3] - frames[i, 2, 3]
                jac[0, i] = z_vec[1] * d2 - z_vec[2] * d1
                jac[1, i] = z_vec[2] * d0 - z_vec[0] * d2
                jac[2, i] = z_vec[0] * d1 - z_vec[1] * d0
                jac[3, i] = z_vec[0]
                jac[4, i] = z_vec[1]
                jac[5, i] = z_vec[2]
            # ---- task-space velocity v = [e_p ; k_o e_o] / dt, e_o = vec(R) G
            for r in range(3):
                v[r] = (goal[k, t, r] - end[r, 3]) / dt
            for c in range(3):
                e_o = 0.0
                for r in range(3):
                    for i in range(3):
                        e_o += end[r, i] * orientation_map[3 * r + i, c]
                v[3 + c] = (orientation_gain * e_o) / dt
            # ---- J J^T, the singular-damping test and lambda^2
            for r in range(6):
                for c in range(r + 1):
                    acc = 0.0
                    for i in range(n):
                        acc += jac[r, i] * jac[c, i]
                    jjt[r, c] = acc
                    jjt[c, r] = acc
                    shifted[r, c] = acc
            for r in range(6):
                shifted[r, r] -= threshold2
            lam2 = damping2
            if not cholesky(shifted, low):  # s_min <= eps: the smooth extra damping
                singular[k, t] = True
                s_min2 = min_eigenvalue(jjt, work)
                if s_min2 < 0.0:
                    s_min2 = 0.0
                if threshold2 > 0.0:
                    ratio2 = min(s_min2 / threshold2, 1.0)
                else:  # eps = 0 (numpy: x / 0 = inf, 0 / 0 = nan)
                    ratio2 = 1.0 if s_min2 > 0.0 else math.nan
                lam2 = damping2 + singular_damping2 * (1.0 - ratio2)
            else:
                singular[k, t] = False
            for r in range(6):
                jjt[r, r] += lam2
            # ---- null-space velocity z: rest-posture pull and joint-limit push
            for j in range(n):
                if zones_disjoint:
                    push = q[j]
                    if push < zone_lower[j]:
                        push = zone_lower[j]
                    if push > zone_upper[j]:
                        push = zone_upper[j]
                    push -= q[j]
                else:
                    push = max(zone_lower[j] - q[j], 0.0) - max(q[j] - zone_upper[j], 0.0)
                z[j] = null_gain * (rest[j] - q[j]) + limit_gain * push
            # ---- qd = z + J^T (J J^T + lambda^2 I)^-1 (v - J z)
            for r in range(6):
                acc = 0.0
                for j in range(n):
                    acc += jac[r, j] * z[j]
                rhs[r] = v[r] - acc
            if not cholesky(jjt, low):  # lambda^2 > 0 keeps it definite: only NaN gets here
                for r in range(6):
                    sol[r] = math.nan
            else:
                cholesky_solve(low, rhs, sol)
            # ---- explicit Euler step and the clip to the joint limits
            for j in range(n):
                acc = 0.0
                for r in range(6):
                    acc += jac[r, j] * sol[r]
                step = q[j] + (z[j] + acc) * dt
                unclipped[k, t + 1, j] = step
                if step < lower[j]:
                    step = lower[j]
                if step > upper[j]:
                    step = upper[j]
                qs[k, t + 1, j] = step
