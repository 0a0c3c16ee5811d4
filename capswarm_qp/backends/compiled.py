"""The package's compiled kernels (numba): the ball projection and the dual Newton
iteration of a batch of swarms, every Newton step, projection and line-search
evaluation of every swarm in one call.

Every compiled function that a cached one calls lives in this file: numba's on-disk
cache of a function is invalidated by its own file's timestamp only.

Formulation documents: ``formulations/smooth_commands.md`` ("Rate limits") and
``formulations/dual_newton.md``. A swarm's arithmetic depends on its own data only: the
same bits alone and in any batch.

Per swarm b, with multipliers lam ``(m,)``:

    y = u - J^T lam / 2,   x = Proj_{B_i (n R_i)}(y) per unit (balls.project's cases),
    g = J x - task - R lam                                   (the dual gradient)
    H = (1/2) sum_i J_i D_i J_i^T + R (+ ridge trace/m I where a unit is not inside)

with J_i the ``(m, 3)`` block of unit i and D_i = k_i (I - a_i a_i^T - b_i b_i^T) the
projection's generalised Jacobian (a projector scaled: :func:`_hessian` forms the sum as
one product W W^T). The direction solves H d = g (Gaussian elimination
with partial pivoting; m is the number of objectives plus active rows); it must be an
ascent one (g.d >= ``ASCENT`` |g|^2 / trace H), else the ridged system's, else g. The
step is 1 unless phi'(s) = g(lam + s d).d turns negative there without convergence; then
the root of phi' is searched by regula falsi with the Illinois rule and bisection as the
safeguard, until |phi'(s)| <= ``tolerance`` phi'(0) or 30 evaluations (O(m n) each).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..jit import jit

#: Case codes of :class:`~capswarm_qp.backends.balls.Projection`.
INSIDE, SPEED, RATE, CIRCLE = 0, 1, 2, 3

F64 = NDArray[np.float64]


@jit
def project_units(y: F64, r: F64, c: F64, s: F64, rate_limited: bool, x: F64, kk: F64,
                  a: F64, bb: F64, case: NDArray[np.int8]) -> None:
    """x = Proj(y) per unit ``(n, 3)`` into ``x`` and D's data into ``kk``, ``a``, ``bb``,
    ``case`` (compiled; :func:`project` is the array interface, the dual Newton kernel
    calls it per swarm). The cases in order: the speed ball; where its answer leaves the
    rate ball (by more than ``s`` where the balls meet, else never), the rate ball; where
    that leaves the speed ball or y is inside the rate ball, the circle."""
    for i in range(y.shape[0]):
        y0, y1, y2 = y[i, 0], y[i, 1], y[i, 2]
        ny = np.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        ri = r[i]
        k = ri / (ny if ny > ri else ri)
        x0, x1, x2 = y0 * k, y1 * k, y2 * k
        cs = INSIDE
        a0 = a1 = a2 = b0 = b1 = b2 = 0.0
        if ny > ri:
            cs = SPEED
            a0, a1, a2 = y0 / ny, y1 / ny, y2 / ny
        if rate_limited:
            c0, c1, c2, si = c[i, 0], c[i, 1], c[i, 2], s[i]
            nc = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            reach = si if nc <= ri + si else np.inf  # the two balls share a point
            d0, d1, d2 = x0 - c0, x1 - c1, x2 - c2
            if np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) > reach:
                w0, w1, w2 = y0 - c0, y1 - c1, y2 - c2
                nw = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
                kw = si / (nw if nw > si else si)
                p0, p1, p2 = c0 + w0 * kw, c1 + w1 * kw, c2 + w2 * kw
                x0, x1, x2, k, cs = p0, p1, p2, kw, RATE
                a0, a1, a2 = w0 / nw, w1 / nw, w2 / nw
                if not (np.sqrt(p0 * p0 + p1 * p1 + p2 * p2) <= ri * (1.0 + 1e-12)
                        and not nw <= si):
                    # the circle: x = h e + rho t, t the unit part of y normal to e
                    ncc = nc if nc > 1e-300 else 1e-300
                    e0, e1, e2 = c0 / ncc, c1 / ncc, c2 / ncc
                    h = (ri * ri - si * si + nc * nc) / (2.0 * ncc)
                    rho2 = ri * ri - h * h
                    rho = np.sqrt(rho2 if rho2 > 0.0 else 0.0)
                    ye = y0 * e0 + y1 * e1 + y2 * e2
                    t0, t1, t2 = y0 - ye * e0, y1 - ye * e1, y2 - ye * e2
                    npp = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
                    if npp <= 1e-15:  # y on the axis: any direction normal to e
                        if abs(e0) < 0.9:  # e x (1, 0, 0)
                            t0, t1, t2 = 0.0, e2, -e1
                        else:  # e x (0, 1, 0)
                            t0, t1, t2 = -e2, 0.0, e0
                        nt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
                    else:
                        nt = npp
                    t0, t1, t2 = t0 / nt, t1 / nt, t2 / nt
                    x0, x1, x2 = h * e0 + rho * t0, h * e1 + rho * t1, h * e2 + rho * t2
                    k = rho / (npp if npp > 1e-300 else 1e-300)
                    cs = CIRCLE
                    a0, a1, a2, b0, b1, b2 = e0, e1, e2, t0, t1, t2
        x[i, 0], x[i, 1], x[i, 2], kk[i], case[i] = x0, x1, x2, k, cs
        a[i, 0], a[i, 1], a[i, 2] = a0, a1, a2
        bb[i, 0], bb[i, 1], bb[i, 2] = b0, b1, b2


#: A Newton direction d is taken as an ascent direction of the concave dual where
#: g . d >= ASCENT |g|^2 / trace(H): an exact solve of a positive definite H gives
#: g . H^-1 g >= |g|^2 / lambda_max >= |g|^2 / trace(H) [-].
ASCENT = 1e-3
#: Evaluations of one line search at most (after the full step).
SEARCH_TRIALS = 30
#: W W^T of the Hessian through BLAS from 3 n m^2 products on (0.8 against 0.5 us in
#: loops at (m, n) = (4, 8), 1.3 against 1.9 us at (8, 40)).
GEMM_FROM = 4096


@jit
def _point(J, task, u, r, c, s, rl, R, has_R, reg, lam, y, x, kk, a, bb, case, g):
    """The primal point and the dual gradient of one swarm at ``lam`` (into the
    buffers y, x, kk, a, bb, case, g)."""
    m, n = J.shape[0], u.shape[0]
    for i in range(n):
        for q in range(3):
            acc = 0.0
            for j in range(m):
                acc += J[j, 3 * i + q] * lam[j]
            y[i, q] = u[i, q] - 0.5 * acc
    project_units(y, r, c, s, rl, x, kk, a, bb, case)
    for j in range(m):
        acc = 0.0
        for i in range(n):
            for q in range(3):
                acc += J[j, 3 * i + q] * x[i, q]
        acc -= task[j]
        if has_R:
            for l in range(m):
                acc -= R[j, l] * lam[l]
        else:
            acc -= reg[j] * lam[j]
        g[j] = acc


@jit
def _hessian(J, kk, a, bb, case, R, has_R, reg, ridge, H, W):
    """H = (1/2) sum_i k_i J_i P_i J_i^T + R (+ the ridge where a unit is not inside) into
    ``H``: W W^T (BLAS from ``GEMM_FROM`` on; its lower triangle) with the workspace W
    ``(m, 3n)`` of blocks sqrt(k_i / 2) J_i P_i, since P_i = I - a_i a_i^T - b_i b_i^T
    is a projector (a_i, b_i orthonormal or zero)."""
    m, n = J.shape[0], kk.shape[0]
    clipped = False
    for i in range(n):
        w = np.sqrt(0.5 * kk[i])
        clipped = clipped or case[i] != INSIDE
        for j in range(m):
            ja = J[j, 3 * i] * a[i, 0] + J[j, 3 * i + 1] * a[i, 1] + J[j, 3 * i + 2] * a[i, 2]
            jb = (J[j, 3 * i] * bb[i, 0] + J[j, 3 * i + 1] * bb[i, 1]
                  + J[j, 3 * i + 2] * bb[i, 2])
            for q in range(3):
                W[j, 3 * i + q] = w * (J[j, 3 * i + q] - ja * a[i, q] - jb * bb[i, q])
    if 3 * n * m * m >= GEMM_FROM:
        np.dot(W, W.T, H)
    else:
        for j in range(m):
            for l in range(j + 1):
                acc = 0.0
                for q in range(3 * n):
                    acc += W[j, q] * W[l, q]
                H[j, l] = acc
    tr = 0.0
    for j in range(m):
        tr += H[j, j]
        for l in range(j):
            H[l, j] = H[j, l]
    extra = 0.0
    if clipped:
        q = tr / m
        extra = ridge * (q if q > 1e-300 else 1e-300)
    for j in range(m):
        if has_R:
            for l in range(m):
                H[j, l] += R[j, l]
        else:
            H[j, j] += reg[j]
        H[j, j] += extra


@jit
def _solve(H, g, d, aug):
    """d = H^-1 g by Gaussian elimination with partial pivoting on the augmented matrix
    ``aug`` ``(m, m + 1)``, a workspace that it fills with [H | g]; False where a pivot
    is zero or the answer is not finite."""
    m = g.shape[0]
    aug[:, :m] = H
    aug[:, m] = g
    for col in range(m):
        p = col
        for row in range(col + 1, m):
            if abs(aug[row, col]) > abs(aug[p, col]):
                p = row
        if not abs(aug[p, col]) > 0.0:
            return False
        if p != col:
            for q in range(col, m + 1):
                aug[p, q], aug[col, q] = aug[col, q], aug[p, q]
        for row in range(col + 1, m):
            f = aug[row, col] / aug[col, col]
            if f != 0.0:
                for q in range(col, m + 1):
                    aug[row, q] -= f * aug[col, q]
    for row in range(m - 1, -1, -1):
        acc = aug[row, m]
        for q in range(row + 1, m):
            acc -= aug[row, q] * d[q]
        d[row] = acc / aug[row, row]
    for j in range(m):
        if not abs(d[j]) < np.inf:
            return False
    return True


@jit
def _dot(p, q):
    acc = 0.0
    for j in range(p.shape[0]):
        acc += p[j] * q[j]
    return acc


@jit
def _maxabs(p):
    out = 0.0
    for j in range(p.shape[0]):
        v = abs(p[j])
        if v != v:  # a NaN is the answer (a later finite entry must not replace it)
            return v
        if v > out:
            out = v
    return out


@jit
def _direction(H, g, d, aug, ridge):
    """The Newton direction, or the ridged one, or g (module docstring)."""
    m = g.shape[0]
    tr = 0.0
    for j in range(m):
        tr += H[j, j]
    gg = _dot(g, g)
    if _solve(H, g, d, aug) and _dot(g, d) * tr >= ASCENT * gg:
        return
    q = tr / m
    mu = ridge * (q if q > 1e-300 else 1e-300)
    Hr = H.copy()
    for j in range(m):
        Hr[j, j] += mu
    if _solve(Hr, g, d, aug) and _dot(g, d) * (tr + m * mu) >= ASCENT * gg:
        return
    d[:] = g


@jit
def _finite_data(task, c, s, rate_limited):
    """False where a task entry is not finite or, with rate limits, a centre is not
    finite or a rate is NaN (an infinite task passes |g|_inf <= inf; the projection
    drops a non-finite rate ball)."""
    for j in range(task.shape[0]):
        if not abs(task[j]) < np.inf:
            return False
    if rate_limited:
        for i in range(s.shape[0]):
            if s[i] != s[i]:
                return False
            for q in range(3):
                if not abs(c[i, q]) < np.inf:
                    return False
    return True


@jit
def newton_steps(J, task, u, radius, center, rate, rate_limited, R, has_R, reg,
                 lam, x_out, g_out, it, done, infeasible, evaluations, hist_l, hist_g,
                 scale, cap, watch, strict, ridge, tolerance, steps,
                 keep, held, kk_h, a_h, b_h, case_h, tol, converged, residual, final):
    """Up to ``steps`` Newton steps of every swarm not ``done``, in place:
    - per swarm: ``lam`` ``(B, m)``, the point ``x_out`` ``(B, n, 3)`` and gradient
      ``g_out`` ``(B, m)``; Newton steps ``it``, ``done``, ``infeasible``, point
      ``evaluations``, ``scale`` = ``tol`` max(1, |task|_inf), ``converged``
      (|g|_inf <= scale) and ``residual`` (|J x - task|) ``(B,)``, these two where the
      swarm is done or the call ``final``; the runaway history ``hist_l``, ``hist_g``
      ``(B, horizon)``.
    - A swarm is done when |g|_inf <= ``scale`` or at its ``cap``; when its multipliers
      leave the finite range (keeping the last iterate; ``infeasible`` where
      ``strict``); where ``watch``, when |lam| grew more than 4 times in 6 steps while
      |g| fell by less than half; at once, its ``scale`` set to NaN (not converged),
      where its task or rate balls are not finite (:func:`_finite_data`).
    - With ``keep`` (calls of one Newton step each, under a deadline) the point's
      projection data ``kk_h``, ``a_h``, ``b_h``, ``case_h`` are kept per swarm
      (``held``): the next call starts from them, not from a new evaluation."""
    B, m, n = J.shape[0], J.shape[1], u.shape[1]
    horizon = hist_l.shape[1]
    y = np.empty((n, 3))
    xs = np.empty((2, n, 3))
    kks = np.empty((2, n))
    avecs = np.empty((2, n, 3))
    bvecs = np.empty((2, n, 3))
    cases = np.empty((2, n), dtype=np.int8)
    gs = np.empty((2, m))
    H = np.empty((m, m))
    aug = np.empty((m, m + 1))
    d = np.empty(m)
    lt = np.empty(m)
    W = np.empty((m, 3 * n))
    for b in range(B):
        if done[b]:
            continue
        Jb, tb, ub, Rb = J[b], task[b], u[b], R[b if has_R else 0]
        cb, sb = center[b if rate_limited else 0], rate[b if rate_limited else 0]
        top = _maxabs(tb)
        scale[b] = tol * (top if top > 1.0 else 1.0)
        if not _finite_data(tb, cb, sb, rate_limited):
            scale[b] = np.nan  # stops at once and is not converged (a NaN fails both)
        cur = 0
        if keep and held[b]:  # the point at lam[b], as the previous call left it
            xs[cur], gs[cur], kks[cur] = x_out[b], g_out[b], kk_h[b]
            avecs[cur], bvecs[cur], cases[cur] = a_h[b], b_h[b], case_h[b]
        else:
            _point(Jb, tb, ub, radius[b], cb, sb, rate_limited, Rb, has_R, reg, lam[b], y,
                   xs[cur], kks[cur], avecs[cur], bvecs[cur], cases[cur], gs[cur])
            evaluations[b] += 1
        taken = 0
        while True:
            g = gs[cur]
            if not (_maxabs(g) > scale[b] and cap[b] > it[b]):
                done[b] = True
                break
            if taken >= steps:
                break
            _hessian(Jb, kks[cur], avecs[cur], bvecs[cur], cases[cur], Rb, has_R, reg, ridge,
                     H, W)
            _direction(H, g, d, aug, ridge)
            # the line search: the full step unless phi' turns negative there
            new = 1 - cur
            slope0 = _dot(g, d)
            s, lo, hi, dlo, side = 1.0, 0.0, 1.0, slope0, 0
            for trial in range(SEARCH_TRIALS + 1):
                for j in range(m):
                    lt[j] = lam[b, j] + s * d[j]
                _point(Jb, tb, ub, radius[b], cb, sb, rate_limited, Rb, has_R, reg, lt, y,
                       xs[new], kks[new], avecs[new], bvecs[new], cases[new], gs[new])
                evaluations[b] += 1
                ds = _dot(gs[new], d)
                if trial == 0:
                    if not (ds < -1e-9 * abs(slope0) and _maxabs(gs[new]) > scale[b]):
                        break
                    dhi = ds
                elif abs(ds) <= tolerance * abs(slope0):
                    break
                elif ds > 0:
                    if side == 1:
                        dhi *= 0.5  # hi kept a second time (Illinois)
                    lo, dlo, side = s, ds, 1
                else:
                    if side == -1:
                        dlo *= 0.5
                    hi, dhi, side = s, ds, -1
                if trial == SEARCH_TRIALS:
                    break
                t = hi - dhi * (hi - lo) / (dhi - dlo) if dhi != dlo else 0.5 * (lo + hi)
                s = t if lo < t < hi else 0.5 * (lo + hi)
            it[b] += 1
            taken += 1
            if not (_maxabs(lt) < 1e15 and _maxabs(gs[new]) < np.inf):
                # the multipliers ran away: for the strict dual the signature of an
                # unattainable task; the last iterate stays
                infeasible[b] = strict[b]
                done[b] = True
                break
            lam[b, :] = lt
            cur = new
            if horizon > 0:
                k = it[b] - 1
                hist_l[b, k] = np.sqrt(_dot(lt, lt))
                hist_g[b, k] = np.sqrt(_dot(gs[cur], gs[cur]))
                if (it[b] >= 6 and watch[b]
                        and hist_l[b, k] > 4.0 * max(hist_l[b, k - 5], 1e-300)
                        and hist_g[b, k] > 0.5 * hist_g[b, k - 5]):
                    infeasible[b] = True
                    done[b] = True
                    break
        x_out[b] = xs[cur]
        g_out[b] = gs[cur]
        if keep:
            kk_h[b], a_h[b], b_h[b], case_h[b] = kks[cur], avecs[cur], bvecs[cur], cases[cur]
            held[b] = True
        if not (final or done[b]):
            continue
        converged[b] = _maxabs(gs[cur]) <= scale[b]
        acc2 = 0.0
        for j in range(m):  # |J x - task|
            acc = -tb[j]
            for i in range(n):
                for q in range(3):
                    acc += Jb[j, 3 * i + q] * xs[cur, i, q]
            acc2 += acc * acc
        residual[b] = np.sqrt(acc2)
