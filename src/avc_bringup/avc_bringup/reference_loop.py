"""A straightforward per-sample implementation of the paper's algorithms (the reference form).

Written independently of the block cores, as plainly as the equations read: one Python
iteration per sample, explicit delay lines, np.dot per filter. It serves two purposes: the test
that the block cores at N = 1 equal the per-sample algorithm, and the speed baseline of
bench/paper_benchmark.py ("a straightforward per-sample numpy loop").

Signals are injected (reference x, disturbance d, unit probe source), so no random stream or
plant model is shared with the cores. Sign convention e = d + S * (y + v') (Eqs. 15-17).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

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
    # Robust modified algorithm (docs/ALGORITHM.md): LS Q, q with S_hat * y, gate + watchdog,
    # probe-power-normalised S_hat step while W is held, tracking step while W adapts.
    q_method: str = 'ls'  # 'ls' | 'nlms'
    q_memory: float = 1000.0
    q_reg: float = 1e-5
    q_control: bool = True
    gate: bool = True
    gate_ratio: float = 0.02
    gate_tau: int = 50
    watchdog_factor: float = 2.0
    track_factor: float = 0.01
    normalize_probe: bool = True
    probe_floor: float = 0.01
    # Loop-gain tracking (anc_controller.fxlms.LoopGainTracker): least squares of e_w on the
    # reference window and S_hat * y; W rescaled and the W step mu_w / rho when it acts.
    gain_track: bool = False
    gain_track_memory: float = 1000.0
    gain_track_info: float = 10.0
    gain_track_t: float = 5.0
    gain_track_band: float = 2.0
    # (The fall estimate, gain_fall, works on the harmonic amplitudes of whole frames: there is
    # no per-sample form of it, and this loop refuses it.)
    gain_fall: bool = False
    # Divergence watchdog without the gate (AdaptiveController._guard_frame): P(e_w) over
    # watchdog_tau against watchdog_ref_factor x a slow reference; W reset, step backed off.
    watchdog_ungated: bool = False
    watchdog_ref_factor: float = 3.0
    watchdog_tau: float = 2000.0
    watchdog_memory: float = 10000.0
    watchdog_backoff: float = 0.5
    watchdog_mu_floor: float = 0.125


#: Pipeline method -> the per-sample loop's method.
LOOP_METHODS = {'modified': 'modified', 'modified-plain': 'modified', 'eriksson': 'eriksson',
                'fxlms-true-s': 'fxlms'}


def loop_params_of(run: Any) -> LoopParams:
    """The LoopParams of a pipeline RunConfig: every field taken, by name, from the run's
    controller and identifier configurations (then the run itself)."""
    sources = (run.controller_config(), run.identifier_config(), run)
    values = {}
    for f in dataclasses.fields(LoopParams):
        for src in sources:
            if hasattr(src, f.name):
                values[f.name] = getattr(src, f.name)
                break
    values['method'] = LOOP_METHODS[run.method]
    values['taps'] = run.taps
    return LoopParams(**values)


def run_loop(p: LoopParams, x: np.ndarray, d: np.ndarray, s_true: np.ndarray,
             probe_unit: np.ndarray, s_fixed: np.ndarray | None = None,
             s_after: np.ndarray | None = None,
             change_at: int | None = None) -> dict[str, np.ndarray]:
    """Run the closed loop sample by sample.

    :param p: parameters.
    :param x: (T, I) reference.
    :param d: (T, K) disturbance at the error sensors.
    :param s_true: (K, J, Ls) true secondary path (the plant).
    :param probe_unit: (T, J) unit-variance probe source.
    :param s_fixed: (K, J, L) S_hat for 'fxlms'.
    :param s_after: (K, J, Ls) true secondary path from sample ``change_at`` on (applied to the
        whole input history, as the FIR benchmark plant does).
    :return: e, e_w, y, v (T, .), the final w, q, s_hat, gain_events [(sample + 1, rho)] and
        guard_events [(sample + 1, W step scale)] (the ungated watchdog's resets).
    """
    if p.gain_fall:
        raise ValueError('gain_fall has no per-sample form (it needs whole frames)')
    t_len, n_ref = x.shape
    n_err = d.shape[1]
    n_act = s_true.shape[1]
    lt = p.taps
    ls_true = s_true.shape[2] if s_after is None else max(s_true.shape[2], s_after.shape[2])
    s_now = np.zeros((n_err, n_act, ls_true))
    s_now[:, :, :s_true.shape[2]] = s_true
    sigma = np.sqrt(p.probe_variance)
    step_s = 0.0 if p.probe_variance == 0 else p.mu_s / (lt * p.probe_variance)
    w = np.zeros((n_act, n_ref, lt))
    q = np.zeros((n_err, n_ref, lt))
    s_hat = (s_fixed.copy() if (s_fixed is not None and p.method == 'fxlms')
             else np.zeros((n_err, n_act, lt)))
    xbuf = np.zeros((n_ref, lt))  # xbuf[i, l] = x_i(n - l)
    xfbuf = np.zeros((n_err, n_act, n_ref, lt))  # xf[k, j, i](n - l)
    vbuf = np.zeros((n_act, lt))  # v'_j(n - l), as used by S_hat
    ubuf = np.zeros((n_act, ls_true))  # u_j(n - l), the plant's secondary path input
    gain = 0.0
    ybuf = np.zeros((n_act, lt))  # y_j(n - l), for S_hat * y in q
    nq = n_ref * lt
    rq = np.zeros((nq, nq))  # LS Q: sum lam^(n-m) x(m) x(m)^T over the stacked (i, l) window
    cq = np.zeros((nq, n_err))  # ... sum lam^(n-m) x(m) t(m)^T
    lam = 1.0 - 1.0 / p.q_memory
    gated = p.gate and p.method != 'fxlms'
    g_dec = 1.0 - 1.0 / p.gate_tau
    p_es = p_m = p_w = p_open = 0.0  # gate / watchdog powers (one supervisor, K summed)
    is_open = not gated
    s_open = s_hat.copy()
    p_v = p.probe_variance
    fired = False
    hold = 0  # samples without S_hat updates after a watchdog reset (the identifier's hold-off)
    rho = 1.0  # loop gain (gain_track): G, [a | b], z.z, z.e, e.e, count, with forgetting
    g_lam = 1.0 - 1.0 / p.gain_track_memory
    t_g = np.zeros((nq, nq))
    t_ab = np.zeros((nq, 2 * n_err))
    t_zz = t_ze = t_ee = t_m = 0.0
    gain_events = []
    guarded = p.watchdog_ungated and not gated and p.watchdog_ref_factor > 0
    g_a, g_b = 1.0 - 1.0 / p.watchdog_tau, 1.0 - 1.0 / p.watchdog_memory
    g_fast = g_ref = 0.0  # the ungated watchdog: fast power, reference, hold-off, started
    g_hold, g_started = 0, False
    scale = 1.0  # the W step scale (its back-off)
    guard_events = []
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
        qx = qn.copy()  # Q * x alone (the LS target below adds it back to e_s)
        ybuf = np.roll(ybuf, 1, axis=1)
        ybuf[:, 0] = y
        sy = np.array([sum(np.dot(s_hat[k, j], ybuf[j]) for j in range(n_act))
                       for k in range(n_err)])  # S_hat * y, with the S_hat in force now
        if p.method == 'modified' and p.q_control:
            qn = qn + sy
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
        if change_at is not None and n == change_at:
            s_now = np.zeros((n_err, n_act, ls_true))
            s_now[:, :, :s_after.shape[2]] = s_after
        e = d[n] + np.array([sum(np.dot(s_now[k, j], ubuf[j]) for j in range(n_act))
                             for k in range(n_err)])
        # Identification (Eqs. 15, 17).
        vbuf = np.roll(vbuf, 1, axis=1)
        vbuf[:, 0] = v
        e_w = e - np.array([sum(np.dot(s_hat[k, j], vbuf[j]) for j in range(n_act))
                            for k in range(n_err)])
        e_s = e_w - qn
        # Gate and watchdog (the same state machine in the controller and the identifier).
        if gated:
            p_es = g_dec * p_es + (1 - g_dec) * float(np.mean(e_s * e_s))
            m = e - e_w
            p_m = g_dec * p_m + (1 - g_dec) * float(np.mean(m * m))
            p_w = g_dec * p_w + (1 - g_dec) * float(np.mean(e_w * e_w))
            fired = False
            if is_open and p.watchdog_factor > 0 and p_w > p.watchdog_factor * p_open:
                # Reset W, back to the S_hat of the opening; re-identify first.
                w[...] = 0.0
                s_hat[...] = s_open
                is_open, fired = False, True
                hold = 1 + lt
            if not is_open and not fired and p_es < p.gate_ratio * p_m:
                is_open, p_open = True, p_w
                s_open = s_hat.copy()
        if p.method != 'fxlms':
            step = step_s
            if p.normalize_probe and p.probe_variance > 0:
                if gated and fired:
                    p_v = max(p_v, p.probe_variance)
                p_v = g_dec * p_v + (1 - g_dec) * float(np.mean(v * v))
                step = p.mu_s / (lt * max(p_v, p.probe_floor * p.probe_variance))
            if gated and is_open:
                step = step_s * p.track_factor
            if hold <= 0:
                for k in range(n_err):
                    for j in range(n_act):
                        s_hat[k, j] += step * e_s[k] * vbuf[j]
            hold = max(0, hold - 1)
        # The ungated divergence watchdog: reset W, back off its step.
        gfired = False
        if guarded:
            pe = float(np.mean(e_w * e_w))
            if not g_started:
                g_fast = g_ref = pe
                g_started = True
            else:
                g_fast = g_a * g_fast + (1 - g_a) * pe
                if g_hold <= 0 and not g_fast <= p.watchdog_ref_factor * g_ref:
                    gfired = True
                    w[...] = 0.0
                    g_fast = g_ref
                    g_hold = 1 + lt
                    scale = max(scale * p.watchdog_backoff, p.watchdog_mu_floor)
                    guard_events.append((n + 1, scale))
                elif g_hold <= 0:
                    g_ref = g_b * g_ref + (1 - g_b) * pe
                g_hold = max(0, g_hold - 1)
        # Control updates (Eqs. 13, 16, 17).
        eps = e_w if p.method == 'modified' else e
        mu_w = p.mu_w
        if scale != 1.0:
            mu_w = mu_w * scale
        if rho != 1.0:
            mu_w = mu_w / rho
        if is_open and not gfired:
            for j in range(n_act):
                for i in range(n_ref):
                    w[j, i] -= mu_w * sum(xfbuf[k, j, i] * eps[k] for k in range(n_err))
        if p.method == 'modified' and p.q_method == 'ls' and ((gated and fired) or gfired):
            rq[...] = 0.0  # the controller forgets the LS statistics of the transient
            cq[...] = 0.0
        elif p.method == 'modified' and p.q_method == 'ls':
            xs = xbuf.reshape(-1)  # (i, l) stacked
            t = e_s + qx
            rq = lam * rq + np.outer(xs, xs)
            cq = lam * cq + np.outer(xs, t)
            delta = p.q_reg * float(np.trace(rq)) / nq + 1e-12
            q = np.linalg.solve(rq + delta * np.eye(nq), cq).T.reshape(n_err, n_ref, lt)
        elif p.method == 'modified':
            mu_q = p.mu_q / (p.norm_eps + float(np.sum(xbuf * xbuf))) if p.normalize_q else p.mu_q
            for k in range(n_err):
                for i in range(n_ref):
                    q[k, i] += mu_q * e_s[k] * xbuf[i]
        # Loop-gain tracking: e_w = P x + rho S_hat * y + residual, by least squares with
        # forgetting (p eliminated), from L_s samples on, while W adapts; reset by the watchdog.
        if p.gain_track and ((gated and fired) or gfired):
            t_g[...] = 0.0
            t_ab[...] = 0.0
            t_zz = t_ze = t_ee = t_m = 0.0
        elif p.gain_track and n >= lt and is_open:
            xs = xbuf.reshape(-1)
            t_g = g_lam * t_g + np.outer(xs, xs)
            t_ab = g_lam * t_ab + np.outer(xs, np.concatenate((sy, e_w)))
            t_zz = g_lam * t_zz + float(np.dot(sy, sy))
            t_ze = g_lam * t_ze + float(np.dot(sy, e_w))
            t_ee = g_lam * t_ee + float(np.dot(e_w, e_w))
            t_m = g_lam * t_m + n_err
            delta = p.q_reg * float(np.trace(t_g)) / nq + 1e-300
            sol = np.linalg.solve(t_g + delta * np.eye(nq), t_ab)
            a, b = t_ab[:, :n_err], t_ab[:, n_err:]
            den = t_zz - float(np.sum(a * sol[:, :n_err]))
            num = t_ze - float(np.sum(a * sol[:, n_err:]))
            if den > 0.0:
                rho_est = num / den
                res = t_ee - float(np.sum(b * sol[:, n_err:])) - rho_est * num
                s2 = max(res, 0.0) / max(t_m - nq * n_err - 1.0, 1.0)
                info = den / s2 if s2 > 0.0 else np.inf
                ratio = rho_est / rho
                if (info * rho * rho >= p.gain_track_info
                        and abs(rho_est - rho) * np.sqrt(info) >= p.gain_track_t
                        and (ratio > p.gain_track_band or ratio < -1.0 / p.gain_track_band)):
                    rho_est = np.copysign(min(max(abs(rho_est), 1e-3), 1e3), rho_est)
                    w *= rho / rho_est  # the same S * y with the new gain
                    rho = float(rho_est)
                    gain_events.append((n + 1, rho))
        gain = min(float(np.mean(e_w * e_w)) / p.energy_ref ** 2, p.gain_max)
        for name, val in (('e', e), ('e_w', e_w), ('y', y), ('v', v)):
            out[name][n] = val
    out.update(w=w, q=q, s_hat=s_hat, gain_events=gain_events, guard_events=guard_events)
    return out
