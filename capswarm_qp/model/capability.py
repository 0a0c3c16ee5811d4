"""Capability function of one unit at one objective point: paper eq. (1), (2), (5).

Formulation document: ``formulations/capability_coverage.md``.

With ERRATA items 1 and 2 applied: d is the 3-D Euclidean distance, and in the d < k
branch the chain rule gives the factor pi / (2 k) (the paper prints pi / 2, which
matches only for k = 1).

    f(d) = G sin^M(pi/2 * d/k)             d <  k
    f(d) = G sin(pi/2 * exp(A (k - d)))    d >= k

f is C^1, peaks at d = k with value G, and vanishes at d = 0 and as d -> inf.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

_HALF_PI = 0.5 * np.pi
#: Number of (unit, objective) pairs from which the near branch is evaluated only where
#: it applies (below, both branches everywhere: fewer calls).
_MASKED_FROM = 256


def capability(
    d: ArrayLike, G: ArrayLike, A: ArrayLike, k: ArrayLike, M: float | NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Capability value and its derivative with respect to the distance.

    All array arguments broadcast against each other (typically ``d`` is ``(m, n)`` and
    the per-unit parameters are ``(n,)``).

    Args:
        d: Unit-objective distances [m], >= 0.
        G: Peak capability (value at d = k) [capability units].
        A: Decay rate of the far tail [1/m].
        k: Distance of peak capability [m], > 0.
        M: Exponent of the near branch [-], >= 1 (a number, or an array that broadcasts).

    Returns:
        ``(f, df_dd)``: the capability [capability units] and its derivative with respect
        to d [capability units / m], both broadcast to the common shape.
    """
    d = np.asarray(d, dtype=float)
    G = np.asarray(G, dtype=float)
    A = np.asarray(A, dtype=float)
    k = np.asarray(k, dtype=float)
    near = d < k
    # far branch (exponent clipped at 0 so the near side never overflows)
    e = np.exp(A * np.minimum(k - d, 0.0))
    arg = _HALF_PI * e
    f_far = G * np.sin(arg)
    df_far = -A * G * np.cos(arg) * arg
    if near.size < _MASKED_FROM or f_far.shape != near.shape:
        s = _HALF_PI * np.minimum(d, k) / k
        sin_s = np.sin(s)
        f_near = G * sin_s**M
        df_near = G * M * sin_s ** (M - 1.0) * np.cos(s) * (_HALF_PI / k)
        return np.where(near, f_near, f_far), np.where(near, df_near, df_far)
    # near branch only where d < k (a few per cent of a batch's pairs), element by
    # element the same ufuncs on the same values
    f, df = f_far, df_far
    if not near.any():
        return f, df
    M_all = np.asarray(M, dtype=float)
    if M_all.size and np.all(M_all == M_all.flat[0]):
        # one exponent: the near pairs gathered, the powers with a Python float exponent
        # as the single swarm's step takes them (numpy squares for ** 2.0, where an
        # exponent array gives libm's pow, 1 ulp off now and then)
        idx = np.flatnonzero(near)
        f, df = np.ascontiguousarray(f), np.ascontiguousarray(df)  # written through views
        dn, kn, Gn = (_gather(x, near.shape, idx) for x in (d, k, G))
        Mn = float(M_all.flat[0])
        s = _HALF_PI * np.minimum(dn, kn) / kn
        sin_s = np.sin(s)
        f.reshape(-1)[idx] = Gn * sin_s**Mn
        df.reshape(-1)[idx] = Gn * Mn * sin_s ** (Mn - 1.0) * np.cos(s) * (_HALF_PI / kn)
        return f, df
    s, t = np.empty(near.shape), np.empty(near.shape)  # exponents per swarm: masked
    np.minimum(d, k, out=s, where=near)
    np.multiply(_HALF_PI, s, out=s, where=near)
    np.divide(s, k, out=s, where=near)
    sin_s = np.sin(s, out=np.empty(near.shape), where=near)
    np.power(sin_s, M, out=t, where=near)
    np.multiply(G, t, out=f, where=near)
    np.power(sin_s, M - 1.0, out=t, where=near)
    np.multiply(G * M, t, out=t, where=near)
    np.multiply(t, np.cos(s, out=s, where=near), out=t, where=near)
    np.multiply(t, _HALF_PI / k, out=df, where=near)
    return f, df


def _gather(x: NDArray[np.float64], shape: tuple[int, ...], idx: NDArray[np.intp]
            ) -> NDArray[np.float64]:
    """``x`` broadcast to ``shape`` at the flat indices ``idx``."""
    full = x if x.shape == shape else np.broadcast_to(x, shape)
    return full.reshape(-1)[idx]
