"""Online secondary-path identification with an injected probe (pure numpy, no rclpy).

The identifier owns S_hat (K sensors x J actuators x L_s taps) and the probe v' it injects
through the actuators. Per sample n (paper Eqs. 15, 17, 19; Fig. 13)::

    e_w(n)  = e(n) - sum_j sum_l S_hat[k, j, l] v'_j(n - l)       e with the probe removed, Eq. 17
    e_s(n)  = e_w(n) - q(n)            (q = Q * x from the controller; e_s = e_w without Q)
    S_hat[k,j,l] <- S_hat[k,j,l] + mu_n e_s,k(n) v'_j(n - l)        LMS, Eq. 15 with e' -> e_s
    v'_j(n+1) = v_j(n+1) * g(n),  g(n) = mean_k e_w,k(n)^2 / e_ref^2  energy-weighted, Eq. 19

with the step mu_n (docs/ALGORITHM.md):
    gate closed (W held):   mu_n = mu_s / (L max(P(v'), probe_floor sigma^2))  (normalize_probe;
                            P(v') = exponential average of v'^2 over gate_tau samples, reset
                            to >= sigma^2 when the watchdog fires)
    gate open (W adapts):   mu_n = track_factor mu_s / (L sigma^2)
    paper / plain:          mu_n = mu_s / (L sigma^2)
where mu_s, during the pre-identification with ``preid_anneal`` = a > 0, decays as mu_s n1 / n
once n (the samples identified) passes n1 = a L / mu_s, a LMS time constants (docs/ALGORITHM.md,
"Annealed pre-identification").
The gate is the controller's (avc_common.supervisor), run here on the same e, e_w, e_s with the
same parameters, so that both nodes switch on the same sample.

v is zero-mean white Gaussian of variance sigma^2 (the paper's "variance sigma"), drawn from a
seeded PCG64 stream per frame in (sample, actuator) order. e_w(n) depends on v'(n), so the gain
uses e_w one sample late (Eq. 19 read causally); in frames of N samples the gain of frame k+1 is
the mean energy of e_w over frame k (at N = 1: exactly Eq. 19 one sample late).

Probe kinds: 'energy' (Eq. 19, the paper's), 'constant' (Eriksson: v' = v), 'off'. During an
offline pre-identification (the first ``preid_samples``) the probe is constant whatever the kind.

Block form: S_hat is frozen within a frame and its update is the sum of the per-sample terms.

By default (avc_common.kernels.ENABLED) update() runs the per-frame arithmetic, the gate /
watchdog included, as one compiled call (avc_common.kernels.identify_frame); the numpy form
(``fast=False``) is the reference it is tested against. Both agree to floating-point rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from avc_common import kernels
from avc_common.config import param, validate
from avc_common.fir import SampleDelay, TapDelayLine
from avc_common.supervisor import IdentificationSupervisor

PROBES = ('energy', 'constant', 'off')
#: Samples of the unit probe stream drawn at a time by the kernel form.
UNIT_BLOCK = 1024


@dataclass
class IdentifierConfig:
    """Parameters of the online secondary-path identification."""

    taps: int = param(32, 'length L_s of each secondary-path estimate [taps]', lo=1, hi=4096,
                      read_only=True)
    s_hat_delay: int = param(0, 'samples of I/O delay before S_hat: the identified path is '
                             'z^-D S_hat(z), D the frames a rig\'s DAQ buffers a drive (set by '
                             'the launcher from the bridge\'s backend) times N; S_hat\'s taps '
                             'then cover the path itself, not the buffering',
                             lo=0, hi=10**6, read_only=True)
    mu_s: float = param(0.5, 'step size mu_s of S_hat (Eq. 15), per unit probe variance: the '
                        'applied step is mu_s / (L_s sigma^2)', lo=0.0, hi=100.0)
    probe: str = param('energy', "probe v': 'energy' (Eq. 19), 'constant' (Eriksson) or 'off'",
                       choices=PROBES, read_only=True)
    probe_variance: float = param(0.001, 'variance sigma^2 of the white probe v [actuator unit^2]',
                                  lo=0.0, hi=1e6)
    energy_ref: float = param(1.0, 'error level e_ref of the Eq. 19 gain g = e_w^2 / e_ref^2 '
                              '[sensor unit]; 0: measured, e_ref^2 = the mean e_w^2 over the '
                              'second half of the pre-identification (the uncontrolled level: '
                              'g = 1 there, and g falls with the attenuation)', lo=0.0, hi=1e12)
    energy_ref_factor: float = param(1.0, 'with energy_ref = 0: e_ref^2 = this factor x the '
                                     'measured uncontrolled level (the probe is then at its '
                                     'pre-identification size when the error is this many '
                                     'times the uncontrolled power)', lo=1e-6, hi=1e6)
    probe_weight: str = param('e_w', "the error whose energy weights the probe (Eq. 19): "
                              "'e_w' (the paper), or 'q' (the part of e_w the reference "
                              "predicts, q = Q * x + S_hat * y from the controller: the "
                              "residual of the controlled orders, without the probe's own "
                              "unmodelled response, which otherwise holds a loud probe up "
                              "while S_hat is wrong); not with decentralized",
                              choices=('e_w', 'q'), read_only=True)
    held_probe: bool = param(False, 'with the gate: while it is closed after the start of '
                             'control (W held at zero, e.g. after a watchdog reset), the probe is '
                             "the pre-identification's constant probe (g = 1): a "
                             're-identification at its accuracy, instead of the Eq. 19 probe '
                             'capped by probe_ratio', read_only=True)
    probe_ratio: float = param(0.0, 'with energy_ref = 0: cap the Eq. 19 gain so that the '
                               'modelled probe response is at most this fraction of the '
                               'uncontrolled error power, both measured in the second half of '
                               'the pre-identification (gain_max = sqrt(ratio P(e_w) / '
                               'P(S_hat v\'))); 0: no cap (gain_max alone)', lo=0.0, hi=1e6)
    gain_min: float = param(0.0, 'floor of the Eq. 19 gain g (0: the paper)', lo=0.0, hi=1e6)
    gain_max: float = param(1.0, 'ceiling of the Eq. 19 gain g (inf: the paper); bounds the probe '
                            'power so that a large error cannot feed back through it',
                            lo=0.0, hi=float('inf'))
    gate: bool = param(True, 'mirror the controller\'s identification gate (avc_common.supervisor, '
                       'same parameters as the controller\'s): full step mu_s while W is held, '
                       'track_factor mu_s while W adapts')
    gate_ratio: float = param(0.02, 'gate threshold on P(e_s) / P(S_hat * v\') (= the '
                              'controller\'s)', lo=0.0, hi=1e6)
    gate_tau: int = param(50, 'time constant of the gate power estimates [samples] (= the '
                          'controller\'s)', lo=1, hi=10**7)
    watchdog_factor: float = param(2.0, 'watchdog factor (= the controller\'s); 0: off', lo=0.0,
                                   hi=1e6)
    track_factor: float = param(0.01, 'S_hat step while the gate is open (W adapting), relative '
                                'to mu_s: W transients leave d + S*y in e_s that Q has not yet '
                                'followed, which would otherwise swamp the probe', lo=0.0,
                                hi=1.0)
    normalize_probe: bool = param(True, 'while W is held, S_hat step per unit of the probe power '
                                  'actually applied, mu_s / (L max(P(v\'), probe_floor '
                                  'sigma^2)), P(v\') averaged over gate_tau; else per unit '
                                  'sigma^2, mu_s / (L sigma^2)')
    probe_floor: float = param(0.01, 'floor of the normalising probe power, relative to sigma^2',
                               lo=1e-6, hi=1.0)
    use_q: bool = param(True, 'subtract q = Q * x from e_w before the S_hat update (Fig. 13)')
    leak_s: float = param(0.0, 'leakage of S_hat', lo=0.0, hi=1.0)
    decentralized: bool = param(False, 'identify only the paths k = j (needs J = K) and weight '
                                'probe j by the energy of e_w,j alone', read_only=True)
    preid_samples: int = param(0, 'samples of offline pre-identification (constant probe, no '
                               'control) before control starts', lo=0, hi=10**9, read_only=True)
    preid_anneal: float = param(0.0, 'pre-identification: after this many LMS time constants '
                                'L_s / mu_s [samples] the S_hat step decays as n1 / n '
                                '(stochastic approximation: S_hat tends to the least-squares '
                                'estimate over the pre-identification instead of keeping the '
                                "constant step's misadjustment, which swamps S where it is "
                                'small); 0: constant step (the paper)', lo=0.0, hi=1e6,
                                read_only=True)
    seed: int = param(0, 'seed of the probe stream (PCG64)', lo=0, hi=2**63 - 1, read_only=True)


@dataclass(frozen=True)
class IdentifierOutput:
    """The identifier's outputs for one frame: e_w (N, K) and e_s (N, K)."""

    e_w: np.ndarray
    e_s: np.ndarray


def _identifier_output(e_w: np.ndarray, e_s: np.ndarray, _new=object.__new__) -> IdentifierOutput:
    """IdentifierOutput(e_w=e_w, e_s=e_s) without the frozen dataclass's __init__ (~1 us per
    frame: it sets each field through object.__setattr__); the same object."""
    out = _new(IdentifierOutput)
    d = out.__dict__
    d['e_w'] = e_w
    d['e_s'] = e_s
    return out


def _sum_squares(q: np.ndarray | None) -> float:
    """sum q^2 of a frame (0 without q)."""
    return 0.0 if q is None else float(np.vdot(q, q))


class OnlineIdentifier:
    """LMS identification of S_hat from the probe it injects; see the module docstring."""

    def __init__(self, config: IdentifierConfig, num_actuators: int, num_errors: int,
                 s_hat0: np.ndarray | None = None,
                 probe_source: np.ndarray | None = None, fast: bool | None = None) -> None:
        """Build an identifier with S_hat = s_hat0 (default zero) and no probe history.

        :param config: parameters (validated here).
        :param num_actuators: J.
        :param num_errors: K.
        :param s_hat0: optional (K, J, L_s) initial estimate (e.g. from offline identification).
        :param probe_source: optional injected (T, J) unit-variance probe source, used instead
            of the seeded stream (for comparisons with an independent implementation).
        :param fast: use the compiled kernels (default: avc_common.kernels.ENABLED).
        """
        self.config = validate(config)
        kernels.coerce_scalars(self.config)  # ints in float fields -> floats (kernel types)
        self.j, self.k = num_actuators, num_errors
        if config.decentralized and self.j != self.k:
            raise ValueError('decentralized identification needs J = K, '
                             f'got J={self.j}, K={self.k}')
        self._mask = (np.repeat(np.eye(self.k, self.j), config.taps, axis=1)
                      if config.decentralized else None)  # (K, J L_s)
        # contiguous: its frames are then the compiled probe kernel's one array layout
        self._source = (None if probe_source is None
                        else np.ascontiguousarray(probe_source, dtype=float))
        if self._source is not None and (self._source.ndim != 2 or self._source.shape[1] != self.j):
            raise ValueError(f'probe_source must have shape (T, {self.j})')
        self.s_hat = np.zeros((self.k, self.j, config.taps))  # (K, J, L_s)
        if s_hat0 is not None:
            s_hat0 = np.asarray(s_hat0, dtype=float)
            if s_hat0.shape != self.s_hat.shape:
                raise ValueError(f's_hat0 must have shape {self.s_hat.shape}, got {s_hat0.shape}')
            self.s_hat[...] = s_hat0
        self._rng = np.random.Generator(np.random.PCG64(config.seed))
        self._v_line = TapDelayLine(self.j, config.taps)
        # the probe as it reaches the error frame: v'(n - D) (D = s_hat_delay; None for 0)
        self._v_delay = SampleDelay(self.j, config.s_hat_delay) if config.s_hat_delay else None
        self._s2 = self.s_hat.reshape(self.k, -1)  # (K, J L_s) view, the regressor layout
        self._s_open = self._s2.copy()  # S_hat when the gate last opened (watchdog restore)
        # samples left without S_hat updates after a watchdog reset (an array: kernel state)
        self._hold = np.zeros(1, dtype=np.int64)
        # Eq. 19 gain for the next frame (per actuator if decentralised): e_w(-1) = 0 -> v'(0) = 0.
        self.gain: float | np.ndarray = 0.0
        self.samples = 0  # samples identified so far
        self._mu = config.mu_s  # mu_s of the frame in update()
        # e_ref^2 of the Eq. 19 gain; energy_ref = 0: measured over the second half of the
        # pre-identification ([sum e_w^2, count] meanwhile, e_ref^2 = 1 until it is known)
        if not config.energy_ref and not config.preid_samples:
            raise ValueError('energy_ref = 0 (measured) needs a pre-identification '
                             '(preid_samples > 0)')
        self.energy_ref2 = config.energy_ref ** 2 if config.energy_ref else 1.0
        self._ref_acc = [0.0, 0, 0.0]  # sum e_w^2, count, sum (S_hat v')^2
        self.gain_max = config.gain_max  # the ceiling in force (probe_ratio may lower it)
        # probe_weight 'q': the energy of q weights the probe (sum q^2 of a frame; 0 without q)
        self._weight_q = None
        if config.probe_weight == 'q':
            if config.decentralized or not config.use_q:
                raise ValueError("probe_weight 'q' needs use_q and one common probe gain "
                                 '(not decentralized)')
            self._weight_q = _sum_squares
        self._pending: np.ndarray | None = None
        self._p_v: float | np.ndarray = (np.full(self.j, config.probe_variance)
                                         if config.decentralized else config.probe_variance)
        # ^ short-term power of the applied probe v' (prior: sigma^2)
        self.fast = kernels.ENABLED if fast is None else fast
        self._ve = np.zeros((self.j, config.taps - 1))  # kernel form: the v' line
        # ... sized for frames of _frame_n samples (e, v of shapes _e_shape, _v_shape)
        self._frame_n, self._e_shape, self._v_shape = 0, (0, self.k), (0, self.j)
        # Kernel form: vv (J,), ww (K,), p_v (G,) (the kernel form of _p_v), the step scratch
        # (K,) and hold (the kernel form of _hold) in one array (kernels.identify_frame's aux).
        g = self.j if config.decentralized else 1
        self._aux = np.zeros(self.j + self.k + g + self.k + 1)
        self._vv, self._ww = self._aux[:self.j], self._aux[self.j:self.j + self.k]
        self._p_v_fast = self._aux[self.j + self.k:self.j + self.k + g]
        self._p_v_fast[:] = config.probe_variance
        self._step_buf = self._aux[self.j + self.k + g:self.j + self.k + g + self.k]
        self._unit_buf, self._unit_at = np.zeros((0, self.j)), 0  # unit probe drawn ahead
        self._s_open3 = self._s_open.reshape(self.s_hat.shape)  # view
        if self.fast:
            kernels.warm_up()
        self.supervisor = IdentificationSupervisor(config.gate_ratio, config.gate_tau,
                                                   config.watchdog_factor, self.k,
                                                   config.decentralized, enabled=config.gate,
                                                   fast=self.fast)

    @property
    def sigma(self) -> float:
        """Standard deviation of the unit probe v."""
        return math.sqrt(self.config.probe_variance)  # = np.sqrt (IEEE), without its overhead

    def probe(self, n: int) -> np.ndarray:
        """Draw the (n, J) probe v' of the next frame (once per frame, before :meth:`update`)."""
        if self._pending is not None:
            return self._pending
        cfg = self.config
        start = self.samples
        if cfg.probe == 'off' and start >= cfg.preid_samples:
            v = np.zeros((n, self.j))
        else:
            unit = self._unit_probe(n)
            if cfg.probe == 'energy' and start + n > cfg.preid_samples:
                # Eq. 19 from the start of control on; constant during pre-identification.
                first = max(0, cfg.preid_samples - start)
                if self.fast:
                    # In place on a fresh draw; an injected source is copied, not modified.
                    v = unit if self._source is None else np.empty_like(unit)
                    gain = self.gain
                    if gain.__class__ is not np.ndarray:
                        gain = float(gain)
                    # math.sqrt: self.sigma, without the property's overhead
                    kernels.scale_probe(unit, math.sqrt(cfg.probe_variance), gain, first, v)
                else:
                    v = self.sigma * unit
                    v[first:] *= self.gain
            else:
                v = self.sigma * unit
        self._pending = v
        return v

    def update(self, e: np.ndarray, v: np.ndarray, q: np.ndarray | None = None) -> IdentifierOutput:
        """Identify from one frame: the error e (N, K), the probe v (N, J) that was applied,
        and q = Q * x (N, K) from the controller (ignored when ``use_q`` is off). With
        ``s_hat_delay`` D the probe is identified as it reaches e: v'(n - D).
        """
        if self._v_delay is not None:
            v = self._v_delay.push(v)
        self._mu = self.mu_s_now(len(e))  # the frame's mu_s, from the state before it
        return self._update_fast(e, v, q) if self.fast else self._update_numpy(e, v, q)

    def _update_numpy(self, e: np.ndarray, v: np.ndarray,
                      q: np.ndarray | None) -> IdentifierOutput:
        """update() in numpy (the reference form of the kernels)."""
        cfg = self.config
        n = len(e)
        v2 = self._v_line.push(v).reshape(n, -1)  # (N, J L_s): v'_j(n - l)
        e_w = e - v2 @ self._s2.T
        e_s = e_w - q if (cfg.use_q and q is not None) else e_w
        opened = self._supervise(e, e_w, e_s)
        if cfg.probe != 'off' or self.samples < cfg.preid_samples:
            grad = e_s.T @ v2  # (K, J L_s): sum_n e_s,k(n) v'_j(n - l)
            if self._mask is not None:
                grad *= self._mask
            if cfg.leak_s:
                self._s2 *= (1.0 - cfg.leak_s) ** n
            if cfg.decentralized:
                p_v = np.einsum('nj,nj->j', v, v) / n  # (J,) = (K,)
            else:
                p_v = float(np.vdot(v, v)) / v.size
            step = self._step(n, p_v, opened)[:, None]
            if self._hold[0] <= 0:
                self._s2 += step * grad
            self._hold[0] = max(0, self._hold[0] - n)
        if cfg.decentralized:
            w_k = np.einsum('nk,nk->k', e_w, e_w)
            self._measure_ref(n, float(w_k.sum()), e, e_w)
            gain = w_k / (n * self.energy_ref2)
        else:
            w_sum = float(np.vdot(e_w, e_w)) if self._weight_q is None else \
                self._weight_q(q)
            self._measure_ref(n, w_sum, e, e_w)
            gain = w_sum / (e_w.size * self.energy_ref2)
        self._finish(n, gain)
        return IdentifierOutput(e_w=e_w, e_s=e_s)

    def _update_fast(self, e: np.ndarray, v: np.ndarray, q: np.ndarray | None) -> IdentifierOutput:
        """update() by the kernels (same arithmetic as the numpy form)."""
        cfg = self.config
        n = len(e)
        as_input = kernels.as_input
        e, v = as_input(e), as_input(v)
        use_q = cfg.use_q and q is not None
        q = as_input(q) if use_q else e
        if n != self._frame_n:  # frame length changed: the line and the frame shapes
            self._ve = kernels.fit_line(self._ve, cfg.taps - 1, n)
            self._frame_n, self._e_shape, self._v_shape = n, (n, self.k), (n, self.j)
        e_shape = self._e_shape
        if e.shape != e_shape or v.shape != self._v_shape or q.shape != e_shape:
            raise ValueError(f'update() needs e, q (N, {self.k}) and v (N, {self.j}), got '
                             f'{e.shape}, {q.shape}, {v.shape}')
        e_w = np.empty(e_shape)
        e_s = np.empty(e_shape) if use_q else e_w
        sup = self.supervisor
        gate = cfg.gate
        # Config scalars go straight in (kernels.coerce_scalars made the float fields floats).
        fires, starts, _, w_sum = kernels.identify_frame(
            e, v, q, self.s_hat, self._ve, use_q, e_w, e_s, gate, sup._state, sup._flags,
            (1.0 - 1.0 / sup.tau) ** n if gate else 1.0, sup.ratio, sup.watchdog_factor,
            sup.decentralized, self._s_open3,
            cfg.probe != 'off' or self.samples < cfg.preid_samples,
            (1.0 - cfg.leak_s) ** n if cfg.leak_s else 1.0,
            self._frame_step(),
            cfg.normalize_probe, self._mu, cfg.taps, cfg.probe_variance, cfg.probe_floor,
            cfg.track_factor, (1.0 - 1.0 / cfg.gate_tau) ** n,
            self.samples + n > cfg.preid_samples, self._aux)
        if gate:
            sup.record(n, fires, starts)
        if self._weight_q is not None:
            w_sum = self._weight_q(q)
        if not cfg.energy_ref:
            self._measure_ref(n, float(self._ww.sum()) if cfg.decentralized else w_sum, e, e_w)
        if cfg.decentralized:
            self._finish(n, self._ww / (n * self.energy_ref2))
        else:  # _finish, inlined (per-sample frames)
            gain = w_sum / (e_w.size * self.energy_ref2)
            # = min(max(gain, gain_min), gain_max) (the same result, NaN included; cheaper)
            if cfg.gain_min > gain:
                gain = cfg.gain_min
            if self.gain_max < gain:
                gain = self.gain_max
            self.gain = gain
            self.samples += n
            self._pending = None
            if cfg.held_probe and gate and not sup.any_open:
                self.gain = 1.0
        return _identifier_output(e_w, e_s)

    def _supervise(self, e: np.ndarray, e_w: np.ndarray, e_s: np.ndarray) -> np.ndarray | None:
        """Run the gate / watchdog; snapshot / restore S_hat; the gate state (None: no gate)."""
        if not self.config.gate:
            return None
        sup = self.supervisor
        opened = sup.update(e, e_w, e_s)
        if sup.any_started:  # snapshot the estimate that opened the gate
            rows = np.broadcast_to(sup.started, (self.k,))
            self._s_open[rows] = self._s2[rows]
        if sup.any_fired:  # watchdog: back to that estimate, then re-identify
            rows = np.broadcast_to(sup.fired, (self.k,))
            self._s2[rows] = self._s_open[rows]
            # ... once the plant's response to the discarded control has passed: for L_s
            # samples it is in e_s (and in q through S_hat * y), where the restart step,
            # normalised to the small probe, would amplify it into S_hat (docs/ALGORITHM.md)
            self._hold[0] = len(e) + self.config.taps
        return opened

    def _step(self, n: int, p_v: float | np.ndarray, opened: np.ndarray | None) -> np.ndarray:
        """The S_hat step per sensor row k (K,) for this frame; updates P(v') with the frame's
        mean probe power p_v (per actuator j = k if decentralised)."""
        cfg = self.config
        if not cfg.decentralized:
            return self._step_common(n, p_v, opened)
        # Step per sensor row k (decentralised: row k <-> actuator j = k).
        step = np.full(self.k, self._frame_step())
        var = cfg.probe_variance
        if cfg.normalize_probe and var > 0:
            # While W is held: per unit of the probe power actually applied (the Eq. 19
            # gain makes it g^2 sigma^2 << sigma^2), P(v') averaged over gate_tau samples
            # and floored at probe_floor sigma^2; reset to sigma^2 when the watchdog fires
            # (the faded probe of the converged loop must not inflate the restart step).
            decay = (1.0 - 1.0 / cfg.gate_tau) ** n
            if opened is not None and self.supervisor.fired.any():
                self._p_v = np.where(self.supervisor.fired, np.maximum(self._p_v, var),
                                     self._p_v)
                if not cfg.decentralized:
                    self._p_v = float(self._p_v[0])
            self._p_v = decay * self._p_v + (1.0 - decay) * p_v
            step[:] = self._mu / (cfg.taps * np.maximum(self._p_v,
                                                                cfg.probe_floor * var))
        if opened is not None and self.samples + n > cfg.preid_samples and opened.any():
            # W adapts in this frame (gate open): tracking step, per unit sigma^2 (never per
            # unit of the faded probe power, which would amplify the residual as e_w -> 0).
            rows = np.broadcast_to(opened, (self.k,))
            step[rows] = self._frame_step() * cfg.track_factor
        return step

    def _step_common(self, n: int, p_v: float, opened: np.ndarray | None) -> np.ndarray:
        """:meth:`_step` with one gate for all sensors: the same arithmetic on Python floats
        (a frame costs a few us of numpy scalar calls otherwise)."""
        cfg = self.config
        step = self._frame_step()
        var = cfg.probe_variance
        if cfg.normalize_probe and var > 0:
            decay = (1.0 - 1.0 / cfg.gate_tau) ** n
            if opened is not None and self.supervisor.any_fired:
                self._p_v = max(self._p_v, var)
            self._p_v = decay * self._p_v + (1.0 - decay) * p_v
            step = self._mu / (cfg.taps * max(self._p_v, cfg.probe_floor * var))
        if (opened is not None and self.samples + n > cfg.preid_samples
                and self.supervisor.any_open):
            step = self._frame_step() * cfg.track_factor
        self._step_buf[:] = step
        return self._step_buf

    def _measure_ref(self, n: int, w_sum: float, e: np.ndarray, e_w: np.ndarray) -> None:
        """energy_ref = 0: accumulate e_w^2 (and, for probe_ratio, (e - e_w)^2 = (S_hat v')^2)
        over the frames wholly in the second half of the pre-identification; after each,
        e_ref^2 = energy_ref_factor x their mean e_w^2 and the gain ceiling from probe_ratio
        (called before ``samples`` moves on)."""
        cfg = self.config
        if cfg.energy_ref:
            return
        pre = cfg.preid_samples
        start, end = self.samples, self.samples + n
        if start >= pre // 2 and end <= pre:
            acc = self._ref_acc
            acc[0] += w_sum
            acc[1] += e_w.size
            if cfg.probe_ratio:
                r = e - e_w
                acc[2] += float(np.vdot(r, r))
            # the running mean, so that a frame that straddles the end of the
            # pre-identification is already weighted by it
            w_acc, count, v_acc = acc
            if w_acc > 0.0 and math.isfinite(w_acc):
                self.energy_ref2 = cfg.energy_ref_factor * w_acc / count
                if cfg.probe_ratio and v_acc > 0.0 and math.isfinite(v_acc):
                    self.gain_max = min(cfg.gain_max, math.sqrt(cfg.probe_ratio * w_acc / v_acc))

    def _finish(self, n: int, gain: float | np.ndarray) -> None:
        """Clip the Eq. 19 gain for the next frame (mean e_w^2 / e_ref^2 of this frame);
        count the samples."""
        cfg = self.config
        if cfg.decentralized:
            self.gain = np.clip(gain, cfg.gain_min, self.gain_max)
        else:
            self.gain = min(max(gain, cfg.gain_min), self.gain_max)
            if cfg.held_probe and cfg.gate and not self.supervisor.any_open:
                self.gain = 1.0
        self.samples += n
        self._pending = None

    def _unit_probe(self, n: int) -> np.ndarray:
        if self._source is None:
            if not self.fast:
                return self._rng.standard_normal((n, self.j))
            # The same stream drawn ahead in blocks (a draw fills its array element by element
            # from the bit generator, so block boundaries change no number): one generator
            # call per block instead of per frame. Fresh blocks: handed-out views stay valid.
            buf, at = self._unit_buf, self._unit_at
            if at + n > len(buf):
                rest = buf[at:]
                draw = max(UNIT_BLOCK, n - len(rest))
                buf = np.concatenate((rest, self._rng.standard_normal((draw, self.j))))
                self._unit_buf, at = buf, 0
            self._unit_at = at + n
            return buf[at:at + n]
        start = self.samples
        if start + n > len(self._source):
            raise ValueError(f'probe_source has {len(self._source)} samples; the run needs '
                             f'{start + n}')
        return self._source[start:start + n]

    def advance(self, v: np.ndarray) -> None:
        """A frame whose errors are not identified (free-running: its error frame came in a
        burst, or not at all) while its probe v (N, J) was driven: the probe lines move on by
        it, so that the next frames pair each error with the probe that made it (with a bulk
        delay D, skipping the frame instead pairs the next D samples with the probe of a frame
        too early, and throws S_hat back until the delay line holds only later frames)."""
        v = np.asarray(v, dtype=float)
        if self._v_delay is not None:
            v = self._v_delay.push(v)
        n = len(v)
        if self.fast:
            if n != self._frame_n:
                self._ve = kernels.fit_line(self._ve, self.config.taps - 1, n)
                self._frame_n, self._e_shape, self._v_shape = n, (n, self.k), (n, self.j)
            kernels.shift_in(self._ve, kernels.as_input(v))
        else:
            self._v_line.push(v)
        self._pending = None

    def restart_lines(self) -> None:
        """Free-running: the probe history no longer continues (a resync after a gap, a
        restarted peer): the probe lines restart from zero; S_hat and the gain are kept."""
        if self._v_delay is not None:
            self._v_delay.clear()
        self._v_line.clear()
        self._ve[...] = 0.0
        self._pending = None

    def mu_s_now(self, n: int) -> float:
        """mu_s for the frame of n samples about to be identified: ``mu_s``, or during an
        annealed pre-identification (``preid_anneal``) mu_s n1 / m once m > n1 = preid_anneal
        L_s / mu_s, m the samples identified at the frame's end. A watchdog's
        re-identification keeps the constant step (docs/ALGORITHM.md, "Annealed
        pre-identification")."""
        cfg = self.config
        if not cfg.preid_anneal or cfg.mu_s <= 0.0 or self.samples >= cfg.preid_samples:
            return cfg.mu_s
        m = self.samples + n
        n1 = cfg.preid_anneal * cfg.taps / cfg.mu_s
        return cfg.mu_s if m <= n1 else cfg.mu_s * n1 / m

    def _frame_step(self) -> float:
        """The LMS step mu_s / (L_s sigma^2) of the frame in update() (mu_s: its mu_s_now)."""
        var = self.config.probe_variance
        return 0.0 if var == 0 else self._mu / (self.config.taps * var)

    @property
    def step_size(self) -> float:
        """The LMS step mu_s / (L_s sigma^2) of the next sample (0 when the probe variance
        is 0; mu_s annealed in the pre-identification, :meth:`mu_s_now`)."""
        var = self.config.probe_variance
        return 0.0 if var == 0 else self.mu_s_now(1) / (self.config.taps * var)


def delta_s_db(s_true: np.ndarray, s_hat: np.ndarray) -> float:
    """Identification error Delta S = 10 log10(||S - S_hat||^2 / ||S||^2) [dB].

    The shorter of the two is zero-padded to the longer length.
    """
    taps = max(s_true.shape[-1], s_hat.shape[-1])
    a = np.zeros(s_true.shape[:-1] + (taps,))
    b = np.zeros(s_hat.shape[:-1] + (taps,))
    a[..., :s_true.shape[-1]] = s_true
    b[..., :s_hat.shape[-1]] = s_hat
    return float(10.0 * np.log10(np.sum((a - b) ** 2) / np.sum(a * a)))


def delta_s_at_db(s_true: np.ndarray, s_hat: np.ndarray, freqs: np.ndarray | list[float],
                  fs: float) -> np.ndarray:
    """Identification error at each frequency f [Hz]: 20 log10 ||S(f) - S_hat(f)|| / ||S(f)||
    [dB], the Frobenius norm of the K x J path's frequency response (the shorter FIR is
    zero-padded)."""
    taps = max(s_true.shape[-1], s_hat.shape[-1])
    z = np.exp(-2j * np.pi * np.outer(np.asarray(freqs, dtype=float), np.arange(taps)) / fs)
    pad = [(0, 0)] * (s_true.ndim - 1)
    a = np.pad(s_true, pad + [(0, taps - s_true.shape[-1])]) @ z.T  # (K, J, F)
    b = np.pad(s_hat, pad + [(0, taps - s_hat.shape[-1])]) @ z.T
    return 20.0 * np.log10(np.linalg.norm(a - b, axis=(0, 1)) / np.linalg.norm(a, axis=(0, 1)))

