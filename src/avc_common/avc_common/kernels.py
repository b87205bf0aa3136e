"""Compiled per-frame kernels of the adaptive cores (controller, identifier, supervisor).

Why: the numpy form of a core costs some 50 small array calls per frame (1-3 us each, whatever
N) plus a LAPACK solve behind its Python wrapper, which caps the per-sample algorithm (N = 1)
at a few thousand samples/s. Here each core method is one compiled call doing the same
arithmetic in plain loops: the numbers equal the numpy form's up to floating-point rounding
(the summation order differs; tests compare both forms).

Compiled with numba, ``cache=True`` (machine code cached in NUMBA_CACHE_DIR, which ./avc points
at .numba_cache/, so only the first process on a machine compiles) and ``fastmath=False``
(strict IEEE semantics, no reassociation or fused multiply-add: results are deterministic and
identical in every process). Loops are ordered so that the innermost one is an axpy over
contiguous memory, which LLVM vectorises without reassociating anything.

Signal history ("ext" lines): a C-channel line with ``hist`` = taps - 1 samples of history is a
C-contiguous (C, hist + N) array holding the history then the current frame of N samples, so
that x_c(n - l) = ext[c, hist + n - l]. :func:`fit_line` resizes it when N changes,
:func:`shift_in` drops the oldest N columns and appends a frame.

Without numba (or with AVC_KERNELS=0 in the environment) :data:`ENABLED` is False and the cores
use their numpy form.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from typing import Any

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is pinned in requirements.txt
    numba = None

#: The cores use these kernels (else their numpy form).
ENABLED: bool = numba is not None and os.environ.get('AVC_KERNELS', '1') != '0'


def _jit(func: Callable[..., Any]) -> Callable[..., Any]:
    if numba is None:  # pragma: no cover
        return func
    return numba.njit(cache=True, fastmath=False, nogil=True, error_model='numpy')(func)


def as_input(a: Any) -> np.ndarray:
    """``a`` as a C-contiguous, writeable float64 array (no copy when it is one already).

    Every kernel argument has this one array type, so that no call compiles a new
    specialisation mid-run (a read-only message buffer would otherwise be a new type).
    """
    if a.__class__ is np.ndarray and a.dtype is _FLOAT64 and a.flags.carray:
        return a  # the usual case, tested cheaply (this runs ~8 times per frame)
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a if a.flags.writeable else a.copy()


_FLOAT64 = np.dtype(np.float64)


def coerce_scalars(config: Any) -> None:
    """Make the values of a config dataclass's float and bool fields floats and bools (in
    place; ints are accepted for them elsewhere).

    The cores pass config values straight to the kernels; an int where a float or a bool is
    expected would compile a second specialisation mid-run (same numbers, seconds of delay).
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(f.default, bool):
            if not isinstance(value, bool):
                setattr(config, f.name, bool(value))
        elif isinstance(f.default, float) and isinstance(value, int):
            setattr(config, f.name, float(value))


_warm = False


def warm_up() -> None:
    """Compile (or load from the cache) every kernel with the argument types the cores use,
    once per process, so that the first frame of a run does not pay for it (~15 s to compile
    on a cold cache, ~0.5 s to load a warm one)."""
    global _warm
    if _warm or not ENABLED:
        return
    n, f = 2, np.zeros
    x, s3, xe, b3 = f((n, 1)), f((1, 1, 2)), f((1, 1 + n)), np.ones((3, 1), dtype=bool)
    # The kernels the cores call from Python (the others are compiled into these).
    control_frame(x, s3, s3, s3, xe, xe.copy(), xe.copy(), True, True, f((n, 1)), f((n, 1)))
    scale_probe(x, 1.0, 1.0, 0, f((n, 1)))
    scale_probe(x, 1.0, f(1), 0, f((n, 1)))
    controller_update(x, x, x, x, True, f((4, 1)), b3.copy(), 0.5, 0.0, 0.0, False, s3.copy(),
                      xe.copy(), True, 0, 0.0, False, 1e-6, 1.0, 1, s3.copy(), f((2, 2)),
                      f((2, 1)), xe, 1.0, 0.0, 0.0, True, 1.0, True, f(4), 0.5, 0.9, 3.0, 3.0,
                      True)
    identify_frame(x, x, x, s3.copy(), xe.copy(), True, f((n, 1)), f((n, 1)), True, f((4, 1)),
                   b3.copy(), 0.5, 0.0, 0.0, False, s3.copy(), True, 1.0, 1.0, True, 0.5, 2,
                   1.0, 0.01, 0.01, 0.5, True, f(5))
    supervise(x, x, x, f((4, 1)), b3.copy(), 0.5, 0.0, 0.0, False)
    _warm = True


def fit_line(ext: np.ndarray, hist: int, n: int) -> np.ndarray:
    """``ext`` with room for a frame of n samples after its ``hist`` samples of history (a new
    array, history kept, when the frame length changes)."""
    if ext.shape[1] == hist + n:
        return ext
    new = np.zeros((ext.shape[0], hist + n))
    if hist:
        new[:, n:] = ext[:, ext.shape[1] - hist:]  # shift_in moves it to the front
    return new


@_jit
def shift_in(ext: np.ndarray, frame: np.ndarray) -> None:
    """Drop the oldest N columns of ext (C, hist + N) and append frame (N, C) as columns."""
    n = frame.shape[0]
    hist = ext.shape[1] - n
    for c in range(ext.shape[0]):
        for t in range(hist):
            ext[c, t] = ext[c, t + n]
        for t in range(n):
            ext[c, hist + t] = frame[t, c]


@_jit
def fir_lines(h: np.ndarray, ext: np.ndarray, n: int) -> np.ndarray:
    """out (M, N): out[m, t] = sum_c sum_l h[m, c, l] x_c(t - l), x in ext (C, hist + N)."""
    nm, nc, taps = h.shape
    hist = ext.shape[1] - n
    out = np.zeros((nm, n))
    if n == 1:  # one sample: plain dot products (same order of the sums, far less overhead)
        for m in range(nm):
            acc = 0.0
            for c in range(nc):
                hm = h[m, c]
                line = ext[c]
                for lag in range(taps):
                    acc += hm[lag] * line[hist - lag]
            out[m, 0] = acc
        return out
    for m in range(nm):
        for c in range(nc):
            _fir_acc(out[m], h[m, c], ext[c], hist, n)
    return out


@_jit
def _fir_acc(dst: np.ndarray, h: np.ndarray, line: np.ndarray, hist: int, n: int) -> None:
    """dst[t] += sum_l h[l] line[hist + t - l], t < n, the lags added one after the other
    (four per pass over dst: the same sums in the same order, a quarter of the traffic)."""
    taps = h.shape[0]
    lag = 0
    while lag + 4 <= taps:
        g0, g1, g2, g3 = h[lag], h[lag + 1], h[lag + 2], h[lag + 3]
        b = hist - lag
        s0, s1 = line[b:b + n], line[b - 1:b - 1 + n]
        s2, s3 = line[b - 2:b - 2 + n], line[b - 3:b - 3 + n]
        for t in range(n):
            dst[t] = (((dst[t] + g0 * s0[t]) + g1 * s1[t]) + g2 * s2[t]) + g3 * s3[t]
        lag += 4
    while lag < taps:
        g = h[lag]
        src = line[hist - lag:hist - lag + n]
        for t in range(n):
            dst[t] += g * src[t]
        lag += 1


@_jit
def _correlate_rev(acc: np.ndarray, gs: np.ndarray, line: np.ndarray, base: int, first: int,
                   n: int) -> None:
    """acc[m] += sum_{first <= t < n} gs[t] line[base + t - l], l = taps - 1 - m (reversed
    lags, so that the inner loop runs forward), taps = len(acc).

    The samples t are added one after the other (four per pass over acc: the same sums in the
    same order, a quarter of the traffic).
    """
    taps = acc.shape[0]
    t = first
    while t + 4 <= n:
        g0, g1, g2, g3 = gs[t], gs[t + 1], gs[t + 2], gs[t + 3]
        b = base + t - taps + 1
        s0, s1 = line[b:b + taps], line[b + 1:b + 1 + taps]
        s2, s3 = line[b + 2:b + 2 + taps], line[b + 3:b + 3 + taps]
        for m in range(taps):
            acc[m] = (((acc[m] + g0 * s0[m]) + g1 * s1[m]) + g2 * s2[m]) + g3 * s3[m]
        t += 4
    while t < n:
        g = gs[t]
        src = line[base + t - taps + 1:base + t + 1]
        for m in range(taps):
            acc[m] += g * src[m]
        t += 1


@_jit
def control_frame(x: np.ndarray, s_hat: np.ndarray, w: np.ndarray, qf: np.ndarray,
                  xe: np.ndarray, ye: np.ndarray, fe: np.ndarray, use_q: bool,
                  q_control: bool, y: np.ndarray, q: np.ndarray) -> None:
    """AdaptiveController.control: push x, y (N, J) = W * x and q (N, K) into the given
    arrays; push xf.

    xe (I, ...), ye (J, ...), fe (K J I, ...) are the x, y and filtered-x lines; channel
    (k, j, i) of fe is xf[k,j,i](n) = sum_l S_hat[k, j, l] x_i(n - l). (Outputs are passed
    in: boxing arrays returned by a compiled function costs ~1 us each.)
    """
    n = x.shape[0]
    nk, nj, ls = s_hat.shape
    ni = x.shape[1]
    shift_in(xe, x)
    hx = xe.shape[1] - n
    y[:] = fir_lines(w, xe, n).T
    if use_q:
        qt = fir_lines(qf, xe, n)
        if q_control:
            shift_in(ye, y)
            qt += fir_lines(s_hat, ye, n)
        q[:] = qt.T
    else:
        q[:] = 0.0
    hw = fe.shape[1] - n
    for c in range(fe.shape[0]):
        row = fe[c]
        for t in range(hw):
            row[t] = row[t + n]
    if n == 1:  # one sample: plain dot products, as fir_lines
        for k in range(nk):
            for j in range(nj):
                sk = s_hat[k, j]
                for i in range(ni):
                    line = xe[i]
                    acc = 0.0
                    for lag in range(ls):
                        acc += sk[lag] * line[hx - lag]
                    fe[(k * nj + j) * ni + i, hw] = acc
        return
    for k in range(nk):
        for j in range(nj):
            for i in range(ni):
                dst = fe[(k * nj + j) * ni + i, hw:hw + n]
                dst[:] = 0.0
                _fir_acc(dst, s_hat[k, j], xe[i], hx, n)


@_jit
def update_w(w: np.ndarray, fe: np.ndarray, eps: np.ndarray, first: int, rows: np.ndarray,
             diagonal: bool, mu_w: float, normalized: bool, norm_eps: float,
             leak: float) -> None:
    """W[j] <- leak W[j] - mu sum_{n >= first} sum_k eps_k(n) xf[k,j,i](n - l), rows j only.

    diagonal: only W_jj (decentralised). normalized: mu = mu_w / (norm_eps + ||xf window||^2 /
    (N - first)) over all channels, as the numpy form.
    """
    nj, ni, lw = w.shape
    n, nk = eps.shape
    hw = fe.shape[1] - n
    m = n - first
    mu = mu_w
    if normalized:
        acc = 0.0
        for c in range(fe.shape[0]):
            for t in range(first, n):
                for lag in range(lw):
                    z = fe[c, hw + t - lag]
                    acc += z * z
        mu = mu_w / (norm_eps + acc / m)
    grad = np.zeros(lw)  # reversed lags: grad[lw - 1 - l]
    for j in range(nj):
        if not rows[j]:
            continue
        if leak != 1.0:
            for i in range(ni):
                for lag in range(lw):
                    w[j, i, lag] *= leak
        for i in range(ni):
            if diagonal and i != j:
                continue
            grad[:] = 0.0
            for k in range(nk):
                _correlate_rev(grad, eps[:, k], fe[(k * nj + j) * ni + i], hw, first, n)
            for lag in range(lw):
                w[j, i, lag] -= mu * grad[lw - 1 - lag]


@_jit
def _windows(xe: np.ndarray, n: int, taps: int) -> np.ndarray:
    """x2 (N, I taps): x2[t, i taps + l] = x_i(t - l), the regressor rows."""
    ni = xe.shape[0]
    hx = xe.shape[1] - n
    x2 = np.empty((n, ni * taps))
    for t in range(n):
        for i in range(ni):
            for lag in range(taps):
                x2[t, i * taps + lag] = xe[i, hx + t - lag]
    return x2


@_jit
def _pivot(a: np.ndarray, k: int) -> bool:
    """Cholesky pivot k: a[k, k] <- sqrt(a[k, k]), row k right of it divided by it."""
    d = a[k, k]
    if not d > 0.0:
        return False
    d = np.sqrt(d)
    a[k, k] = d
    row = a[k, k + 1:]
    for j in range(row.shape[0]):
        row[j] /= d
    return True


@_jit
def _eliminate(a: np.ndarray, p: int, i: int) -> None:
    """Row i (from column i on) -= a[p, i] row p: one step of the outer-product Cholesky."""
    g = a[p, i]
    dst = a[i, i:]
    src = a[p, i:]
    for j in range(dst.shape[0]):
        dst[j] -= g * src[j]


@_jit
def cholesky_upper(a: np.ndarray) -> bool:
    """a[:, :n] = U^T U in place, U in the upper triangle (only the upper triangle is read),
    for a of shape (n, n + m): the m extra columns B become z = U^-T B (forward substitution
    folded into the elimination).

    Right-looking outer-product form, two rows at a time updated by four pivot rows at a time
    (the same operations in the same order as one by one, with a fraction of the memory
    traffic).
    False when a is not numerically positive definite.
    """
    n = a.shape[0]
    k = 0
    while k < n:
        kb = min(k + 4, n)
        for p in range(k, kb):  # the block's own rows, one pivot at a time
            if not _pivot(a, p):
                return False
            for i in range(p + 1, kb):
                _eliminate(a, p, i)
        if kb - k == 4:
            i = kb
            while i + 1 < n:  # two rows per pass: the pivot rows are loaded once for both
                g1, g2, g3, g4 = a[k, i], a[k + 1, i], a[k + 2, i], a[k + 3, i]
                h1, h2, h3, h4 = a[k, i + 1], a[k + 1, i + 1], a[k + 2, i + 1], a[k + 3, i + 1]
                a[i, i] = (((a[i, i] - g1 * g1) - g2 * g2) - g3 * g3) - g4 * g4
                d0, d1 = a[i, i + 1:], a[i + 1, i + 1:]
                s1, s2, s3, s4 = a[k, i + 1:], a[k + 1, i + 1:], a[k + 2, i + 1:], a[k + 3, i + 1:]
                for j in range(d0.shape[0]):
                    u1, u2, u3, u4 = s1[j], s2[j], s3[j], s4[j]
                    d0[j] = (((d0[j] - g1 * u1) - g2 * u2) - g3 * u3) - g4 * u4
                    d1[j] = (((d1[j] - h1 * u1) - h2 * u2) - h3 * u3) - h4 * u4
                i += 2
            if i < n:
                g1, g2, g3, g4 = a[k, i], a[k + 1, i], a[k + 2, i], a[k + 3, i]
                dst = a[i, i:]
                s1, s2, s3, s4 = a[k, i:], a[k + 1, i:], a[k + 2, i:], a[k + 3, i:]
                for j in range(dst.shape[0]):
                    dst[j] = (((dst[j] - g1 * s1[j]) - g2 * s2[j]) - g3 * s3[j]) - g4 * s4[j]
        k = kb
    return True


@_jit
def _back_substitute(a: np.ndarray, x: np.ndarray) -> None:
    """x (n, m) = U^-1 z for a = [U | z] from :func:`cholesky_upper`."""
    n, mcols = x.shape
    xt = np.empty(n)
    for c in range(mcols):
        for k in range(n - 1, -1, -1):  # four partial sums: no add-latency chain
            row = a[k, k + 1:n]
            xs = xt[k + 1:n]
            m4 = row.shape[0] // 4
            s0 = s1 = s2 = s3 = 0.0
            for q in range(m4):
                j = 4 * q
                s0 += row[j] * xs[j]
                s1 += row[j + 1] * xs[j + 1]
                s2 += row[j + 2] * xs[j + 2]
                s3 += row[j + 3] * xs[j + 3]
            for j in range(4 * m4, row.shape[0]):
                s0 += row[j] * xs[j]
            xt[k] = (a[k, n + c] - ((s0 + s1) + (s2 + s3))) / a[k, k]
        for k in range(n):
            x[k, c] = xt[k]


@_jit
def _augmented(a: np.ndarray, b: np.ndarray, delta: float) -> np.ndarray:
    """[a + delta I | b] (n, n + m) (whole rows copied: faster than the upper triangle alone,
    whose lower part nothing reads)."""
    n, mcols = b.shape
    ext = np.empty((n, n + mcols))
    for i in range(n):
        dst = ext[i]
        src = a[i]
        for j in range(n):
            dst[j] = src[j]
        dst[i] += delta
        for c in range(mcols):
            dst[n + c] = b[i, c]
    return ext


@_jit
def spd_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x = a^-1 b for a symmetric positive definite (n, n), given by its upper triangle, and
    b (n, m), by Cholesky. All NaN when a is not numerically positive definite."""
    n, mcols = b.shape
    ext = _augmented(a, b, 0.0)
    x = np.empty((n, mcols))
    if not cholesky_upper(ext):
        x[:] = np.nan
        return x
    _back_substitute(ext, x)
    return x


@_jit
def _regularised_solve(r: np.ndarray, rhs: np.ndarray, q_reg: float) -> np.ndarray:
    """(r + delta I)^-1 rhs, delta = q_reg tr(r) / dim + 1e-12, r symmetric given by its upper
    triangle (Cholesky; LU on the mirrored matrix if that fails)."""
    dim, mcols = rhs.shape
    tr = 0.0
    for a in range(dim):
        tr += r[a, a]
    delta = q_reg * tr / dim + 1e-12
    ext = _augmented(r, rhs, delta)  # Cholesky + forward substitution on [r + delta I | rhs]
    sol = np.empty((dim, mcols))
    if cholesky_upper(ext):
        _back_substitute(ext, sol)
        return sol
    a_mat = r.copy()
    for a in range(dim):
        a_mat[a, a] += delta
        for b in range(a + 1, dim):
            a_mat[b, a] = a_mat[a, b]
    return np.linalg.solve(a_mat, rhs)


@_jit
def _frame_gram(xe: np.ndarray, n: int, lq: int) -> np.ndarray:
    """D = sum_n x(n) x(n)^T (dim, dim) over the frame, x(n)[i lq + l] = x_i(n - l).

    O(I^2 L (N + L)) instead of O(I^2 L^2 N), from the shift structure of the sliding window:
    D[(i,l),(i',l')] = D[(i,l-1),(i',l'-1)] + x_i(-l) x_i'(-l') - x_i(N-l) x_i'(N-l'),
    starting from the lag-0 rows (correlations over the frame).
    """
    ni = xe.shape[0]
    hx = xe.shape[1] - n
    dim = ni * lq
    d = np.zeros((dim, dim))
    acc = np.zeros(lq)  # reversed lags
    for i in range(ni):
        for i2 in range(ni):
            acc[:] = 0.0
            _correlate_rev(acc, xe[i, hx:hx + n], xe[i2], hx, 0, n)
            for l2 in range(lq):  # F[i, i2, l2] = sum_t x_i(t) x_i2(t - l2)
                d[i * lq, i2 * lq + l2] = acc[lq - 1 - l2]
    for i in range(ni):
        for i2 in range(ni):
            for lag in range(1, lq):
                d[i * lq + lag, i2 * lq] = d[i2 * lq, i * lq + lag]
            for lag in range(1, lq):
                a = i * lq + lag
                u0 = xe[i, hx - lag]
                u1 = xe[i, hx + n - lag]
                prev = d[a - 1, i2 * lq:i2 * lq + lq - 1]
                dst = d[a, i2 * lq + 1:i2 * lq + lq]
                head = xe[i2, hx - lq + 1:hx]  # x_i2(-l2) at index lq - 1 - l2, l2 >= 1
                tail = xe[i2, hx + n - lq + 1:hx + n]  # x_i2(N - l2)
                for b in range(lq - 1):  # l2 = b + 1
                    dst[b] = prev[b] + u0 * head[lq - 2 - b] - u1 * tail[lq - 2 - b]
    return d


@_jit
def update_q_ls(qf: np.ndarray, r: np.ndarray, cq: np.ndarray, xe: np.ndarray,
                e_s: np.ndarray, lam: float, q_reg: float, blocks: bool) -> None:
    """LS Q (see AdaptiveController._update_q_ls): t = e_s + Q x, R <- lam R + sum x x^T,
    c <- lam c + sum x t^T, Q^T = (R + delta I)^-1 c; blocks: per k on reference i = k only.

    Only the upper triangle of R is kept up to date (the lower one is never read).
    """
    n, nk = e_s.shape
    ni, lq = qf.shape[1], qf.shape[2]
    hx = xe.shape[1] - n
    dim = ni * lq
    q2 = qf.reshape(nk, dim)
    tt = fir_lines(qf, xe, n)  # (K, N): Q * x, then + e_s: the LS target
    for k in range(nk):
        for t in range(n):
            tt[k, t] += e_s[t, k]
    # R is symmetric: only its upper triangle is updated and read.
    if n * dim <= 2 * ni * ni * (n + lq):  # short frame: the outer products, in place
        x2 = _windows(xe, n, lq)
        for t in range(n):
            xt = x2[t]
            for a in range(dim):
                g = xt[a]
                dst = r[a, a:]
                src = xt[a:]
                if t == 0:
                    for b in range(dim - a):
                        dst[b] = lam * dst[b] + g * src[b]
                else:
                    for b in range(dim - a):
                        dst[b] += g * src[b]
    else:
        d = _frame_gram(xe, n, lq)
        for a in range(dim):
            dst = r[a, a:]
            src = d[a, a:]
            for b in range(dim - a):
                dst[b] = lam * dst[b] + src[b]
    acc = np.zeros(lq)  # reversed lags
    for k in range(nk):
        for i in range(ni):
            acc[:] = 0.0
            _correlate_rev(acc, tt[k], xe[i], hx, 0, n)
            for lag in range(lq):
                a = i * lq + lag
                cq[a, k] = lam * cq[a, k] + acc[lq - 1 - lag]
    if not blocks:
        sol = _regularised_solve(r, cq, q_reg)
        for k in range(nk):
            for a in range(dim):
                q2[k, a] = sol[a, k]
    else:
        for k in range(nk):
            lo = k * lq
            sol = _regularised_solve(np.ascontiguousarray(r[lo:lo + lq, lo:lo + lq]),
                                     np.ascontiguousarray(cq[lo:lo + lq, k:k + 1]), q_reg)
            for a in range(lq):
                q2[k, lo + a] = sol[a, 0]


@_jit
def update_q_nlms(qf: np.ndarray, xe: np.ndarray, e_s: np.ndarray, diagonal: bool, mu_q: float,
                  normalize: bool, norm_eps: float, leak: float) -> None:
    """NLMS Q: Q[k,i,l] <- leak Q[k,i,l] + mu sum_n e_s,k(n) x_i(n - l) (diagonal: i = k only)."""
    n, nk = e_s.shape
    ni, lq = qf.shape[1], qf.shape[2]
    hx = xe.shape[1] - n
    mu = mu_q
    if normalize:
        acc = 0.0
        for i in range(ni):
            for t in range(n):
                for lag in range(lq):
                    z = xe[i, hx + t - lag]
                    acc += z * z
        mu = mu_q / (norm_eps + acc / n)
    grad = np.zeros(lq)  # reversed lags
    for k in range(nk):
        for i in range(ni):
            if leak != 1.0:
                for lag in range(lq):
                    qf[k, i, lag] *= leak
            grad[:] = 0.0
            if not diagonal or i == k:
                _correlate_rev(grad, e_s[:, k], xe[i], hx, 0, n)
            for lag in range(lq):
                qf[k, i, lag] += mu * grad[lq - 1 - lag]


@_jit
def identify_errors(e: np.ndarray, v: np.ndarray, q: np.ndarray, s_hat: np.ndarray,
                    ve: np.ndarray, use_q: bool, e_w: np.ndarray, e_s: np.ndarray,
                    vv: np.ndarray, ww: np.ndarray) -> tuple[float, float]:
    """OnlineIdentifier.update, first half: push v', e_w = e - S_hat * v', e_s = e_w - q into
    the given arrays (e_s may be e_w itself when not use_q).

    vv (J,) <- sum_n v'_j(n)^2, ww (K,) <- sum_n e_w,k(n)^2; returns their totals.
    """
    n, nk = e.shape
    nj = v.shape[1]
    shift_in(ve, v)
    mt = fir_lines(s_hat, ve, n)  # (K, N): S_hat * v'
    for t in range(n):
        for k in range(nk):
            e_w[t, k] = e[t, k] - mt[k, t]
    if use_q:
        for t in range(n):
            for k in range(nk):
                e_s[t, k] = e_w[t, k] - q[t, k]
    v_sum = 0.0
    vv[:] = 0.0
    for t in range(n):
        for j in range(nj):
            z = v[t, j] * v[t, j]
            vv[j] += z
            v_sum += z
    w_sum = 0.0
    ww[:] = 0.0
    for t in range(n):
        for k in range(nk):
            z = e_w[t, k] * e_w[t, k]
            ww[k] += z
            w_sum += z
    return v_sum, w_sum


@_jit
def scale_probe(unit: np.ndarray, sigma: float, gain: float | np.ndarray, first: int,
                out: np.ndarray) -> None:
    """out = sigma unit, rows from ``first`` on times the Eq. 19 gain (scalar or per column)."""
    n, nj = unit.shape
    g = np.broadcast_to(np.asarray(gain, dtype=np.float64), (nj,))
    for t in range(n):
        for j in range(nj):
            z = sigma * unit[t, j]
            out[t, j] = z * g[j] if t >= first else z


@_jit
def update_s_hat(s_hat: np.ndarray, ve: np.ndarray, e_s: np.ndarray, diagonal: bool,
                 leak: float, step: np.ndarray) -> None:
    """S_hat[k] <- leak S_hat[k] + step[k] sum_n e_s,k(n) v'_j(n - l) (diagonal: j = k only)."""
    n = e_s.shape[0]
    nk, nj, ls = s_hat.shape
    hist = ve.shape[1] - n
    grad = np.zeros(ls)  # reversed lags
    for k in range(nk):
        for j in range(nj):
            if leak != 1.0:
                for lag in range(ls):
                    s_hat[k, j, lag] *= leak
            grad[:] = 0.0
            if not diagonal or j == k:
                _correlate_rev(grad, e_s[:, k], ve[j], hist, 0, n)
            st = step[k]
            for lag in range(ls):
                s_hat[k, j, lag] += st * grad[ls - 1 - lag]


@_jit
def controller_update(e: np.ndarray, e_w: np.ndarray, e_s: np.ndarray, eps: np.ndarray,
                      gated: bool,
                      state: np.ndarray, flags: np.ndarray, gate_decay: float, ratio: float,
                      watchdog_factor: float, decentralized: bool, w: np.ndarray,
                      fe: np.ndarray, adapt: bool, first: int, mu_w: float,
                      normalized: bool, norm_eps: float, leak_w: float, q_method: int,
                      qf: np.ndarray, r: np.ndarray, cq: np.ndarray, xe: np.ndarray,
                      lam: float, q_reg: float, mu_q: float, normalize_q: bool,
                      leak_q: float, guarded: bool, guard: np.ndarray, guard_decay: float,
                      ref_decay: float, guard_factor: float,
                      guard_hold: float, lms_w: bool) -> tuple[int, int, bool]:
    """AdaptiveController.update in one call (see its numpy form for the equations).

    eps is the error W adapts on (e_w, e, or the delay-compensated error). (gated) the
    supervisor on the frame, W reset where the watchdog fired; (guarded) the
    ungated watchdog (:func:`guard_frame`), W reset when it fires; W adapted in the rows whose
    gate is open, unless the ungated watchdog fired (adapt: past adapt_after; first: samples of
    the frame before it; leak_w: the frame's leakage factor of W); then Q (q_method 1: LS, 2:
    NLMS with the leakage factor leak_q, 0: none); no W step when not lms_w (the caller makes
    its Newton step). flags (3, G): the supervisor's is_open,
    fired, started. Returns (watchdog fires, gate openings, the ungated watchdog fired).
    """
    nj = w.shape[0]
    is_open, fired = flags[0], flags[1]
    fires = starts = 0
    rows = np.ones(nj, dtype=np.bool_)  # the W rows that adapt in this frame
    if gated:
        fires, starts = supervise(e, e_w, e_s, state, flags, gate_decay, ratio,
                                  watchdog_factor, decentralized)
        for j in range(nj):
            g = j if decentralized else 0
            if fired[g]:  # W reset; Q's LS statistics below (AdaptiveController._supervise)
                w[j] = 0.0
            rows[j] = is_open[g]
    gfire = False
    if guarded and adapt:
        gfire = guard_frame(e_w, guard, guard_decay, ref_decay, guard_factor, guard_hold)
        if gfire:
            for j in range(nj):
                w[j] = 0.0
                rows[j] = False
    if adapt and lms_w:
        any_row = False
        for j in range(nj):
            any_row = any_row or rows[j]
        if any_row:
            update_w(w, fe, eps, first, rows, decentralized, mu_w,
                     normalized, norm_eps, leak_w)
    if q_method == 1 and ((gated and fires > 0) or gfire):
        r[:] = 0.0  # forget the LS statistics of the transient (AdaptiveController.update)
        cq[:] = 0.0
    elif q_method == 1:
        update_q_ls(qf, r, cq, xe, e_s, lam, q_reg, decentralized)
    elif q_method == 2:
        update_q_nlms(qf, xe, e_s, decentralized, mu_q, normalize_q, norm_eps, leak_q)
    return fires, starts, gfire


@_jit
def guard_frame(e_w: np.ndarray, guard: np.ndarray, decay: float, ref_decay: float,
                factor: float, hold: float) -> bool:
    """AdaptiveController._guard_frame (the ungated divergence watchdog) on one frame, in
    place on guard = [P_fast, P_ref, hold, started]; True when it fires."""
    n, nk = e_w.shape
    acc = 0.0
    for t in range(n):
        for k in range(nk):
            z = e_w[t, k]
            acc += z * z
    p = acc / (n * nk)
    if guard[3] == 0.0:
        guard[0] = p
        guard[1] = p
        guard[3] = 1.0
        return False
    guard[0] = decay * guard[0] + (1.0 - decay) * p
    fire = False
    if guard[2] <= 0.0 and not guard[0] <= factor * guard[1]:
        fire = True
        guard[0] = guard[1]
        guard[2] = hold
    elif guard[2] <= 0.0:
        guard[1] = ref_decay * guard[1] + (1.0 - ref_decay) * p
    guard[2] = max(0.0, guard[2] - n)
    return fire


@_jit
def identify_frame(e: np.ndarray, v: np.ndarray, q: np.ndarray, s_hat: np.ndarray,
                   ve: np.ndarray, use_q: bool, e_w: np.ndarray, e_s: np.ndarray,
                   gate: bool, state: np.ndarray, flags: np.ndarray, gate_decay: float,
                   ratio: float, watchdog_factor: float, per_channel: bool,
                   s_open: np.ndarray, learn: bool, leak: float, step_size: float,
                   normalize: bool, mu_s: float, taps: int, var: float, floor: float,
                   track: float, probe_decay: float, after_preid: bool,
                   aux: np.ndarray) -> tuple[int, int, float, float]:
    """OnlineIdentifier.update in one call (see its numpy form for the equations).

    identify_errors, then (gate) the supervisor on the frame with the S_hat snapshot /
    restore, then (learn) the step per sensor row and the S_hat update. flags (3, G): the
    supervisor's is_open, fired, started. aux (J + K + G + K + 1,) holds, one after the other
    (one array: fewer arguments to dispatch), vv (J,) and ww (K,) of identify_errors, p_v
    (G,) the probe-power state (G = J = K per_channel, else 1), step (K,) scratch and hold the
    samples left without S_hat updates after a watchdog reset (an integer, exact in float64).
    Returns (watchdog fires, gate openings, sum v'^2, sum e_w^2).
    """
    nk, nj = s_hat.shape[0], s_hat.shape[1]
    n = e.shape[0]
    is_open, fired, started = flags[0], flags[1], flags[2]
    ng = state.shape[1]
    vv, ww = aux[:nj], aux[nj:nj + nk]
    p_v = aux[nj + nk:nj + nk + ng]
    step = aux[nj + nk + ng:nj + nk + ng + nk]
    hold = aux[nj + nk + ng + nk:]
    v_sum, w_sum = identify_errors(e, v, q, s_hat, ve, use_q, e_w, e_s, vv, ww)
    fires = starts = 0
    if gate:
        fires, starts = supervise(e, e_w, e_s, state, flags, gate_decay, ratio,
                                  watchdog_factor, per_channel)
        for k in range(nk):
            g = k if per_channel else 0
            if started[g]:  # snapshot the estimate that opened the gate
                s_open[k] = s_hat[k]
            if fired[g]:  # watchdog: back to that estimate, no update for n + L_s samples
                s_hat[k] = s_open[k]
                hold[0] = float(n + taps)
    if learn:
        step[:] = step_size
        if normalize and var > 0:
            for g in range(p_v.shape[0]):
                if gate and fires > 0 and fired[g]:
                    p_v[g] = max(p_v[g], var)
                frame = vv[g] / n if per_channel else v_sum / (n * nj)
                p_v[g] = probe_decay * p_v[g] + (1.0 - probe_decay) * frame
            for k in range(nk):
                step[k] = mu_s / (taps * max(p_v[k if per_channel else 0], floor * var))
        if gate and after_preid:
            for k in range(nk):
                if is_open[k if per_channel else 0]:
                    step[k] = step_size * track
        if hold[0] <= 0:
            update_s_hat(s_hat, ve, e_s, per_channel, leak, step)
        hold[0] = max(0.0, hold[0] - n)
    return fires, starts, v_sum, w_sum


@_jit
def supervise(e: np.ndarray, e_w: np.ndarray, e_s: np.ndarray, state: np.ndarray,
              flags: np.ndarray, decay: float, ratio: float, watchdog_factor: float,
              per_channel: bool) -> tuple[int, int]:
    """IdentificationSupervisor.update on one frame; returns (watchdog fires, openings).

    state (4, G) = P_es, P_m, P_w, P_open; G = K (per_channel: one per sensor) or 1 (mean over
    all sensors). flags (3, G) bool = is_open, fired, started, updated in place (one array:
    each array argument of a compiled call costs ~0.1-0.2 us of dispatch).
    """
    is_open, fired, started = flags[0], flags[1], flags[2]
    n, nk = e.shape
    g_n = state.shape[1]
    fires = 0
    starts = 0
    for g in range(g_n):
        lo, hi = (g, g + 1) if per_channel else (0, nk)
        s_es = 0.0
        s_m = 0.0
        s_w = 0.0
        for t in range(n):
            for k in range(lo, hi):
                a = e_s[t, k]
                b = e[t, k] - e_w[t, k]
                c = e_w[t, k]
                s_es += a * a
                s_m += b * b
                s_w += c * c
        cnt = n * (hi - lo)
        state[0, g] = decay * state[0, g] + (1.0 - decay) * (s_es / cnt)
        state[1, g] = decay * state[1, g] + (1.0 - decay) * (s_m / cnt)
        state[2, g] = decay * state[2, g] + (1.0 - decay) * (s_w / cnt)
        opened = is_open[g]
        fire = opened and watchdog_factor > 0 and state[2, g] > watchdog_factor * state[3, g]
        fired[g] = fire
        if fire:
            fires += 1
            opened = False
        start = (not opened) and (not fire) and state[0, g] < ratio * state[1, g]
        started[g] = start
        if start:
            starts += 1
            state[3, g] = state[2, g]
            opened = True
        is_open[g] = opened
    return fires, starts
