"""A straightforward per-sample implementation of the paper's algorithms (the reference form).

Written independently of the block cores, as plainly as the equations read: one Python
iteration per sample, explicit delay lines, np.dot per filter. It serves two purposes: the test
that the block cores at N = 1 equal the per-sample algorithm, and the speed baseline of
bench/paper_benchmark.py ("a straightforward per-sample numpy loop").

Signals are injected (reference x, disturbance d, unit probe source), so no random stream or
plant model is shared with the cores. Sign convention e = d + S * (y + v') (Eqs. 15-17).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class LoopParams:
    """Parameters of the per-sample loop (the same meaning as in the block cores)."""

    method: str = 'modified'  # 'modified' | 'eriksson' | 'fxlms'
    taps: int = 32
    mu_w: float = 0.01
    mu_q: float = 0.5
    normalize_q: bool = True
    mu_s: float = 0.5  # per unit probe variance: applied step mu_s / (taps sigma^2)
    probe_variance: float = 0.001
    gain_max: float = 1.0
    energy_ref: float = 1.0
    force_limit: float = 200.0
    norm_eps: float = 1e-6


def run_loop(p: LoopParams, x: np.ndarray, d: np.ndarray, s_true: np.ndarray,
             probe_unit: np.ndarray, s_fixed: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Run the closed loop sample by sample.

    :param p: parameters.
    :param x: (T, I) reference.
    :param d: (T, K) disturbance at the error sensors.
    :param s_true: (K, J, Ls) true secondary path (the plant).
    :param probe_unit: (T, J) unit-variance probe source.
    :param s_fixed: (K, J, L) S_hat for 'fxlms'.
    :return: e, e_w, y, v (T, .) and the final w, q, s_hat.
    """
    t_len, n_ref = x.shape
    n_err = d.shape[1]
    n_act = s_true.shape[1]
    lt = p.taps
    ls_true = s_true.shape[2]
    sigma = np.sqrt(p.probe_variance)
    step_s = 0.0 if p.probe_variance == 0 else p.mu_s / (lt * p.probe_variance)
    w = np.zeros((n_act, n_ref, lt))
    q = np.zeros((n_err, n_ref, lt))
    s_hat = np.zeros((n_err, n_act, lt)) if s_fixed is None else s_fixed.copy()
    xbuf = np.zeros((n_ref, lt))  # xbuf[i, l] = x_i(n - l)
    xfbuf = np.zeros((n_err, n_act, n_ref, lt))  # xf[k, j, i](n - l)
    vbuf = np.zeros((n_act, lt))  # v'_j(n - l), as used by S_hat
    ubuf = np.zeros((n_act, ls_true))  # u_j(n - l), the plant's secondary path input
    gain = 0.0
    out = {name: np.zeros((t_len, width)) for name, width in
           (('e', n_err), ('e_w', n_err), ('y', n_act), ('v', n_act))}
    for n in range(t_len):
        xbuf = np.roll(xbuf, 1, axis=1)
        xbuf[:, 0] = x[n]
        # Probe, Eq. 19 (gain from e_w of the previous sample).
        if p.method == 'fxlms':
            v = np.zeros(n_act)
        elif p.method == 'eriksson':
            v = sigma * probe_unit[n]
        else:
            v = sigma * probe_unit[n] * gain
        # Control and Q.
        y = np.array([sum(np.dot(w[j, i], xbuf[i]) for i in range(n_ref)) for j in range(n_act)])
        qn = np.array([sum(np.dot(q[k, i], xbuf[i]) for i in range(n_ref))
                       for k in range(n_err)])
        if p.method != 'modified':
            qn[:] = 0.0
        # Filtered reference with the S_hat in force now.
        xfbuf = np.roll(xfbuf, 1, axis=3)
        for k in range(n_err):
            for j in range(n_act):
                for i in range(n_ref):
                    xfbuf[k, j, i, 0] = np.dot(s_hat[k, j], xbuf[i])
        # Drive and plant.
        u = y + v
        if not np.all(np.isfinite(u)):
            u = np.zeros(n_act)
        u = np.clip(u, -p.force_limit, p.force_limit)
        ubuf = np.roll(ubuf, 1, axis=1)
        ubuf[:, 0] = u
        e = d[n] + np.array([sum(np.dot(s_true[k, j], ubuf[j]) for j in range(n_act))
                             for k in range(n_err)])
        # Identification (Eqs. 15, 17).
        vbuf = np.roll(vbuf, 1, axis=1)
        vbuf[:, 0] = v
        e_w = e - np.array([sum(np.dot(s_hat[k, j], vbuf[j]) for j in range(n_act))
                            for k in range(n_err)])
        e_s = e_w - qn
        if p.method != 'fxlms':
            for k in range(n_err):
                for j in range(n_act):
                    s_hat[k, j] += step_s * e_s[k] * vbuf[j]
        # Control updates (Eqs. 13, 16, 17).
        eps = e_w if p.method == 'modified' else e
        for j in range(n_act):
            for i in range(n_ref):
                w[j, i] -= p.mu_w * sum(xfbuf[k, j, i] * eps[k] for k in range(n_err))
        if p.method == 'modified':
            mu_q = p.mu_q / (p.norm_eps + float(np.sum(xbuf * xbuf))) if p.normalize_q else p.mu_q
            for k in range(n_err):
                for i in range(n_ref):
                    q[k, i] += mu_q * e_s[k] * xbuf[i]
        gain = min(float(np.mean(e_w * e_w)) / p.energy_ref ** 2, p.gain_max)
        for name, val in (('e', e), ('e_w', e_w), ('y', y), ('v', v)):
            out[name][n] = val
    out.update(w=w, q=q, s_hat=s_hat)
    return out
