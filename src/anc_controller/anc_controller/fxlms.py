"""Adaptive feedforward controllers: modified FxLMS with Q(z), standard FxLMS, Eriksson baseline.

Pure numpy, no rclpy. Multichannel: I references x, J actuators (control y), K error sensors.
Sign convention (the paper's Eqs. 15-17): the plant adds the control, e = d + S * (y + v').

Per sample n (the paper's algorithm, Figs. 11-13, with the robustness mechanisms of
docs/ALGORITHM.md "Robust modified FxLMS"; the paper's plain form is q_method='nlms',
q_control=False, gate=False)::

    y_j(n)       = sum_i sum_l W[j, i, l] x_i(n - l)                        control,  Eq. 11
    q_k(n)       = sum_i sum_l Q[k, i, l] x_i(n - l)                        Q(z) of Fig. 13
                   [+ sum_j sum_l S_hat[k, j, l] y_j(n - l)  when q_control]
    xf[k,j,i](n) = sum_l S_hat[k, j, l] x_i(n - l)                          filtered-x, Eq. 14
    W[j,i,l]    <- (1 - mu_w gamma_w) W[j,i,l] - mu_w sum_k xf[k,j,i](n - l) eps_k(n)   Eq. 13/16
                   (only while the identification gate is open; avc_common.supervisor)
    Q            'nlms': Q[k,i,l] <- (1 - mu_q gamma_q) Q[k,i,l] + mu_q e_s,k(n) x_i(n - l)
                 'ls':   R <- lam R + x x^T, c <- lam c + x t^T, t = e_s + Q*x,
                         Q^T = (R + delta I)^-1 c,  lam = 1 - 1/q_memory

with eps = e_w (modified, Eq. 17) or e (standard FxLMS, Eriksson), and e_w, e_s formed by the
identifier (secondary_path_id): e_w = e - S_hat * v', e_s = e_w - q. With ``gain_track`` the step
is mu_w / rho and W is rescaled when rho changes: rho is the loop gain of the secondary path
relative to S_hat, tracked from the control's own transients (:class:`LoopGainTracker`: rises
and reversals; with ``gain_fall``, :class:`GainFallEstimator`: falls).
W descends e_w^2; Q learns the part of e_w that the reference predicts (with q_control: the
primary path d = P*x alone), so that e_s is free of it. The gate holds W until
P(e_s) < gate_ratio P(e - e_w); the watchdog resets W and closes the gate when
P(e_w) > watchdog_factor x its level at the opening. Without the gate, ``watchdog_ungated``
is the divergence watchdog: P(e_w) over watchdog_tau samples against watchdog_ref_factor x a slow
reference level (memory watchdog_memory, from the first frame of adaptation, W = 0); when it
fires W is reset to zero and the W step backed off (x watchdog_backoff, floor
watchdog_mu_floor mu_w).

Block form: within a frame of N samples the filters are frozen and each update is the sum of the
N per-sample terms (block LMS). With N = 1 this is exactly the per-sample algorithm.

Two implementations of the same arithmetic: by default (avc_common.kernels.ENABLED) each of
control() / update() is one compiled call (avc_common.kernels) on the signal lines, the gate /
watchdog included; the numpy form (``fast=False``: a few array operations per frame on regressor
windows from avc_common.fir.TapDelayLine) is the reference the kernels are tested against. Both
agree to floating-point rounding (docs/ALGORITHM.md "Implementation and speed"); the compiled
form keeps only the upper triangle of the LS matrix R up to date.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from anc_controller.newton import newton_direction, peak_bounded_fraction
from anc_controller.order_guard import OrderGuard
from avc_common import kernels
from avc_common.config import param, validate
from avc_common.fir import TapDelayLine, fir_apply
from avc_common.supervisor import IdentificationSupervisor

METHODS = ('modified', 'eriksson', 'fxlms')
W_STEPS = ('lms', 'newton')
#: The force limit's weight of the drive power starts from (and falls back to 0 below) this or
#: newton_reg, whichever is larger (anc_controller.newton, force_weight).
FORCE_WEIGHT_FLOOR = 1e-6


@dataclass
class ControllerConfig:
    """Parameters of the adaptive controller (W and Q filters)."""

    method: str = param('modified', 'algorithm: modified FxLMS with Q(z) and e_w (Fig. 13), '
                        'eriksson (online ID, W on the raw error, Fig. 12) or fxlms (fixed S_hat)',
                        choices=METHODS, read_only=True)
    taps_w: int = param(32, 'length L_w of each control filter W_ji [taps]', lo=1, hi=4096,
                        read_only=True)
    taps_q: int = param(32, 'length L_q of each filter Q_ki [taps]', lo=1, hi=4096, read_only=True)
    s_hat_delay: int = param(0, 'samples of I/O delay before S_hat: the model of the secondary '
                             'path is z^-D S_hat(z) (= the identifier\'s s_hat_delay; set by the '
                             'launcher for a rig from its backend\'s buffering)', lo=0,
                             hi=10**6, read_only=True)
    mu_w: float = param(0.01, 'step size mu_w of W (Eq. 13)', lo=0.0, hi=10.0)
    mu_q: float = param(0.5, 'step size mu_q of Q (normalised by the reference power when '
                        'normalize_q)', lo=0.0, hi=10.0)
    q_control: bool = param(True, 'q = Q * x + S_hat * y instead of Q * x: Q then models the '
                            'primary path alone and does not have to follow W (0: the paper)',
                            read_only=True)
    q_method: str = param('ls', "adaptation of Q: 'ls' (exponentially weighted regularised "
                          "least squares, memory q_memory) or 'nlms' (mu_q, the first "
                          "implementation)", choices=('ls', 'nlms'), read_only=True)
    q_memory: float = param(1000.0, 'memory 1 / (1 - lambda) of the LS Q [samples]', lo=1.0,
                            hi=1e9)
    q_reg: float = param(1e-5, 'regularisation of the LS Q relative to the mean reference '
                         'power in its window', lo=0.0, hi=1e6)
    normalize_q: bool = param(True, 'normalised Q step: mu_q / (eps + ||x window||^2), so that '
                              'Q tracks e_w within a few samples whatever the reference level')
    leak_w: float = param(0.0, 'leakage gamma_w of W: W <- (1 - mu_w gamma_w) W - ...', lo=0.0,
                          hi=1.0)
    leak_q: float = param(0.0, 'leakage gamma_q of Q', lo=0.0, hi=1.0)
    normalized: bool = param(False, 'normalised W step: mu_w / (eps + ||xf window||^2)')
    w_step: str = param('lms', "step of W: 'lms' (the FxLMS gradient step of Eq. 13) or "
                        "'newton' (the gradient preconditioned by the frame's filtered-"
                        "reference matrix with an effort weight per block of reference "
                        "channels, anc_controller.newton; mu_w is then the fraction of the "
                        "frame's Newton step, ~0.1-1)", choices=W_STEPS, read_only=True)
    newton_block: int = param(2, 'reference channels per Newton block (2: the cos/sin pair of '
                              'one order)', lo=1, hi=4096, read_only=True)
    newton_reg: float = param(1e-3, 'effort weight of each Newton block relative to its mean '
                              'path gain, per unit reference power', lo=0.0, hi=1e6)
    newton_force_limit: float = param(
        0.0, "w_step='newton': while the peak |y| of a frame exceeds this [actuator unit], the "
        "weight of the drive power in the Newton step doubles per frame (from max(newton_reg, "
        '1e-6); it falls by 0.8 per frame below the limit, to 0), so that a path too weak for the '
        'disturbance cancels the orders that need the least force instead of winding W up '
        'against the drive limit (anc_controller.newton); with L_w = 1 a step is also taken '
        "only as far as the frame's drive stays within it (peak bound); 0: off", lo=0.0,
        hi=1e12)
    order_guard: float = param(
        0.0, "w_step='newton': an order (Newton block) whose line in the error stands this many "
        'times (power) above its level without control is reset to W = 0 and held for 1, 4, '
        '16, ... frames (anc_controller.order_guard): an order the model cannot control is '
        'switched off alone; 0: off', lo=0.0, hi=1e6)
    order_guard_hold: int = param(64, 'longest hold of a tripped order [frames]', lo=1,
                                  hi=1_000_000)
    order_guard_freq_tol: float = param(
        0.02, "an order's level without control holds while its frequency stays within this "
        'fraction of the frequency it was measured at (the order guard; beyond it the order is '
        'not guarded until W is reset)', lo=1e-6, hi=1.0)
    passive_refs: int = param(
        0, "w_step='newton': the last P reference channels are for Q(z) only, their W held at "
        'zero and left out of the Newton step (the aliases of the mesh orders above fs/2 that '
        'the tacho reference carries, GearboxPlant alias_orders: Q predicts them in e_w and '
        'e_s, and no drive at a folded frequency can cancel an alias); a multiple of '
        'newton_block', lo=0, hi=10**6, read_only=True)
    norm_eps: float = param(1e-6, 'regularisation eps of the normalised steps', lo=0.0, hi=1e6)
    decentralized: bool = param(False, 'adapt only W_jj and Q_kk (needs I = J = K): one loop per '
                                'reference/actuator/sensor triple', read_only=True)
    gate: bool = param(True, 'identification gate: W adapts only once the online estimate is '
                       'trustworthy, P(e_s) < gate_ratio P(e - e_w) (ignored by fxlms)')
    gate_ratio: float = param(0.02, 'gate threshold on P(e_s) / P(S_hat * v\') (e - e_w = '
                              'S_hat * v\'): the residual of the identification relative to the '
                              'modelled probe response', lo=0.0, hi=1e6)
    gate_tau: int = param(50, 'time constant of the gate and watchdog power estimates '
                          '[samples]', lo=1, hi=10**7)
    watchdog_factor: float = param(2.0, 'divergence watchdog: reset W to zero and close the gate '
                                   'when P(e_w) exceeds this multiple of its level when the gate '
                                   'opened (W = 0); 0: off. Only with the gate (without it: '
                                   'watchdog_ungated)', lo=0.0, hi=1e6)
    watchdog_ungated: bool = param(False, 'divergence watchdog without the identification gate '
                                   '(only while the gate is off): from the first frame of '
                                   'adaptation on, reset W to zero when P(e_w) over '
                                   'watchdog_tau samples exceeds watchdog_ref_factor x its slow '
                                   'reference (over watchdog_memory samples), and multiply the '
                                   'W step by watchdog_backoff (floor watchdog_mu_floor x mu_w)',
                                   read_only=True)
    watchdog_ref_factor: float = param(3.0, 'the ungated watchdog fires when P(e_w) exceeds this '
                                       'multiple of its reference level; 0: off', lo=0.0,
                                       hi=1e6, read_only=True)
    watchdog_tau: float = param(2000.0, 'time constant of the ungated watchdog\'s error power '
                                '[samples] (longer than a start-up or speed-step transient)',
                                lo=1.0, hi=1e9, read_only=True)
    watchdog_memory: float = param(10000.0, 'memory of the ungated watchdog\'s reference level '
                                   '(exponential average of P(e_w), initialised with the first '
                                   'frame of adaptation, W = 0) [samples]', lo=1.0, hi=1e12,
                                   read_only=True)
    watchdog_backoff: float = param(0.5, 'factor applied to the W step at each ungated watchdog '
                                    'reset', lo=0.0, hi=1.0, read_only=True)
    watchdog_mu_floor: float = param(0.125, 'the backed-off W step never falls below this '
                                     'fraction of mu_w', lo=0.0, hi=1.0, read_only=True)
    delay_compensation: bool = param(False, 'W adapts on the error its present value would make, '
                                     'e_w - S_hat * y + W * x\' (the modified FxLMS of '
                                     'Bjarnason, 1995), instead of e_w: the delay of the '
                                     'secondary path (a rig\'s I/O delay, s_hat_delay) leaves '
                                     'the adaptation loop, whose stable step is then that of a '
                                     'loop without it. Needs q_control (method modified); set '
                                     'by the launcher for a rig', read_only=True)
    adapt_after: int = param(0, 'samples before W adapts (offline pre-identification time)', lo=0,
                             hi=10**9, read_only=True)
    gain_track: bool = param(False, 'track a common gain rho of the secondary path relative to '
                             'S_hat (actuator gain drift, reversed leads) by least squares of e_w '
                             'on [reference, S_hat * y] over the control transients; when the '
                             'estimate exceeds band x rho or changes sign, with significance, W '
                             'is rescaled by rho_old / rho_new and the W step becomes mu_w / '
                             'rho. Needs q_control (method modified)', read_only=True)
    gain_track_memory: float = param(1000.0, 'memory 1 / (1 - lambda) of the loop-gain least '
                                     'squares [samples]', lo=1.0, hi=1e9, read_only=True)
    gain_track_info: float = param(10.0, 'information needed before the loop-gain estimate is '
                                   'used: 1 / variance of the estimate (the energy of S_hat * y '
                                   'outside the span of the reference, over the residual '
                                   'variance)', lo=0.0, hi=1e12, read_only=True)
    gain_track_t: float = param(5.0, 'significance needed: |rho_est - rho| / std(rho_est)',
                                lo=0.0, hi=1e6, read_only=True)
    gain_track_band: float = param(2.0, 'the estimate acts only above band x rho (or reversed): '
                                   'smaller mismatches of S_hat are left to the FxLMS gain '
                                   'margin (and to the identifier), falls to the loop', lo=1.0,
                                   hi=1e6, read_only=True)
    gain_fall: bool = param(False, 'act on falls of the loop gain too (needs gain_track): an '
                            'instrumental-variable estimate from the frame-to-frame changes of '
                            'the harmonic amplitudes of e_w and S_hat * y (GainFallEstimator); '
                            'when it is below gain_fall_ratio x rho, with information and '
                            'significance, W is rescaled and the W step raised as for a rise. '
                            'Needs frames of at least a period of the reference', read_only=True)
    gain_fall_memory: float = param(2250.0, 'memory 1 / (1 - lambda) of the fall estimate\'s '
                                    'sums [samples]', lo=1.0, hi=1e9, read_only=True)
    gain_fall_info: float = param(10.0, 'relative information needed before the fall estimate '
                                  'acts: rho^2 / variance of the estimate', lo=0.0, hi=1e12,
                                  read_only=True)
    gain_fall_t: float = param(1.5, 'significance needed: |rho - c_est| / std(c_est)', lo=0.0,
                               hi=1e6, read_only=True)
    gain_fall_ratio: float = param(0.7, 'the fall estimate acts only below this fraction of rho',
                                   lo=0.0, hi=1.0, read_only=True)
    gain_fall_hold: float = param(5000.0, 'no fall is acted on for this long after a rise or a '
                                  'reversal [samples]: the loop is then near its margin and '
                                  'rings, which the fall model misreads', lo=0.0, hi=1e9,
                                  read_only=True)
    gain_fall_level: bool = param(True, 'size a fall the estimate finds by the level meter '
                                  '(LoopGainMeter): the loop gain along the control after the '
                                  'change over the gain before it, from the disturbance measured '
                                  'at W = 0; the estimate\'s own reading when the meter has no '
                                  'trusted frames (e.g. after a speed change)', read_only=True)


class LoopGainTracker:
    """Least-squares estimate of a common gain rho of the secondary path relative to S_hat.

    Why: the gearbox configuration identifies S_hat offline and then in effect freezes it (the
    Eq. 19 probe cannot rise there, docs/ALGORITHM.md), and its W step leaves a gain margin of
    only ~1.2 on the strongest direction; after the actuators' force constant triples, the loop
    gain triples and W diverges within ~10 frames, long before any probe could re-identify
    S_hat. The control's own transient is the excitation: model, per sensor k and sample n,

        e_w,k(n) = sum_c p_kc r_c(n) + rho z_k(n) + residual,    z = S_hat * y,

    with r the reference window (the Q regressor), p the primary path (nuisance) and z the
    modelled control response (the y line of q). e_w, not e: the probe is not a regressor, as
    its response measures S_hat's broadband mismatch (an incomplete pre-identification) rather
    than the loop gain at the reference frequencies; what S_hat leaves of it is noise here.
    While W is constant z lies in the span of r (rho is not identifiable, and the small W
    fluctuations the loop itself causes bias the estimate), so the estimate is used only once
    it carries enough information: exponentially weighted sums (memory ``memory`` samples) give
    rho_est = (z.e - a^T G^-1 b) / (z.z - a^T G^-1 a) (p eliminated; G = r.r, a = r.z, b = r.e),
    information I = (z.z - a^T G^-1 a) / s^2 (s^2 the residual variance), and :meth:`update`
    reports rho_est when I rho^2 >= ``info`` (the information relative to the gain in force:
    after a fall to rho, W and z are 1/rho times larger, and so would be the information of the
    loop's own biased fluctuations), |rho_est - rho| sqrt(I) >= ``t_min`` and either
    rho_est / rho > band (the loop gain grew: W would diverge) or rho_est / rho < -1/band
    (reversed, by a comparable magnitude: not the near-zero estimates of a clipped drive).
    A tripled gain or a reversal makes the loop diverge, which is informative: detected within
    one or two frames (I ~ 20 - 100). A fall of the gain is not acted on here: the loop stays
    stable (only slower), and after a fall this estimate is biased by the closed loop (W adapts
    on the same e_w); :class:`GainFallEstimator` measures falls. The significance test takes
    the residual for noise:
    on a noise-free plant any shape mismatch of S_hat is "significant" (the FIR benchmark, whose
    configuration re-identifies S_hat with its probe instead and leaves this off).
    """

    def __init__(self, dim: int, sensors: int, memory: float, reg: float, info: float,
                 t_min: float, band: float) -> None:
        self.dim, self.sensors = dim, sensors
        self.memory, self.reg = float(memory), float(reg)
        self.info, self.t_min, self.band = float(info), float(t_min), float(band)
        self.rho = 1.0  # the loop gain in force (relative to S_hat)
        #: the last estimate: (rho_est, t, information) (None before the first)
        self.last: tuple[float, float, float] | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the statistics (after a watchdog reset: the transient is not the plant's)."""
        self._g = np.zeros((self.dim, self.dim))
        self._ab = np.zeros((self.dim, 2 * self.sensors))  # [a | b]
        self._zz = self._ze = self._ee = self._m = 0.0

    def update(self, r: np.ndarray, z: np.ndarray, e: np.ndarray) -> float | None:
        """Add one frame: r (N, dim) reference window, z (N, K) modelled control response,
        e (N, K) error e_w. Return the new loop gain when the estimate acts, else None."""
        lam = (1.0 - 1.0 / self.memory) ** len(r)
        with np.errstate(all='ignore'):  # a diverged run overflows: no estimate then
            self._g *= lam
            self._g += r.T @ r
            self._ab *= lam
            self._ab += r.T @ np.hstack((z, e))
            self._zz = lam * self._zz + float(np.vdot(z, z))
            self._ze = lam * self._ze + float(np.vdot(z, e))
            self._ee = lam * self._ee + float(np.vdot(e, e))
        self._m = lam * self._m + e.size
        g = self._g
        if not (math.isfinite(self._ee) and math.isfinite(self._zz)
                and np.all(np.isfinite(g)) and np.all(np.isfinite(self._ab))):
            return None
        delta = self.reg * float(np.trace(g)) / self.dim + 1e-300
        try:
            sol = np.linalg.solve(g + delta * np.eye(self.dim), self._ab)
        except np.linalg.LinAlgError:
            return None
        k = self.sensors
        a, b = self._ab[:, :k], self._ab[:, k:]
        den = self._zz - float(np.vdot(a, sol[:, :k]))
        num = self._ze - float(np.vdot(a, sol[:, k:]))
        if not den > 0.0:
            return None
        rho = num / den
        res = self._ee - float(np.vdot(b, sol[:, k:])) - rho * num  # residual energy
        s2 = max(res, 0.0) / max(self._m - self.dim * k - 1.0, 1.0)
        info = den / s2 if s2 > 0.0 else math.inf
        t = (rho - self.rho) * math.sqrt(info)
        self.last = (rho, t, info)
        ratio = rho / self.rho
        # information relative to the gain in force: after a fall W (so z) is 1/rho times
        # larger and the loop's own fluctuations would pass an absolute threshold
        if info * self.rho * self.rho >= self.info and abs(t) >= self.t_min and (
                ratio > self.band or ratio < -1.0 / self.band):
            return rho
        return None


class GainFallEstimator:
    """Instrumental-variable estimate of the loop gain from frame-to-frame changes, for falls.

    Why: after the actuators' force constant falls (x 0.3), the loop stays stable but its gain
    is 0.3 of the design's, and the gearbox's f_m line, cancelled into the sensor noise, is no
    longer held (docs/ALGORITHM.md). :class:`LoopGainTracker` cannot measure a fall: its
    sample-level residual is dominated by the uncontrolled 12 f_m line, and W adapts on the
    same e_w, which biases a regression of e_w on z = S_hat * y in closed loop.

    The model, per frame k: E_k and Z_k, the least-squares amplitudes of e_w and z on the
    frame's reference window r (the harmonic content at the reference frequencies: the
    uncontrolled lines and the broadband noise mostly drop out), obey

        dE_k = a dZ_k + b dZ_{k-1} + dM_k,     d: the change from frame k - 1,

    with the primary path gone in the difference, a the gain within the frame and b the part
    of a change of the control that the plant answers in the next frame (its response is
    longer than S_hat); the loop gain relative to S_hat is c = a + b. M_k, the frame's noise,
    enters W (so dZ_{k+1}) through the update, which is the closed-loop bias of a plain fit.
    The instruments dZ_{k-1}, dZ_{k-2} depend on the errors up to frame k - 2 only, so they are
    uncorrelated with dM_k: exponentially weighted sums (memory ``memory`` samples) of
    V X^T, V dE and V V^T give p = (a, b) = (V X^T)^-1 V dE and its covariance
    s^2 (V X^T)^-1 V V^T (V X^T)^-T, hence c and its information I = 1 / var(c). The residual
    scale s^2 is robust: each frame's residual under the estimate before it, clipped at
    ``CLIP``^2 times the scale so far (the change itself is a jump of E that no change of the
    control explains; unclipped it would dominate s^2 for the whole memory). :meth:`update`
    reports a fall when, in two frames in a row, I rho^2 >= ``info``, |rho - c| sqrt(I) >=
    ``t_min`` and 0 < c / rho < ``ratio`` (a fall, of the same sign); it reports the smaller of
    the two falls (one informative frame is one equation for two parameters).

    The estimate needs the loop to move: in steady state the changes are noise and I ~ 0.1;
    on the gearbox, after a fall to 0.3 the re-convergence of W gives I ~ 10 - 40 within 3 - 5
    frames and readings of 0.4 - 0.6 (it under-reads the fall, so the step raised from it stays
    below the design's). The model has one frame of plant tail: a plant answering over more
    frames biases it. Frames must span at least a period of the lowest reference frequency.
    """

    #: residuals are clipped at CLIP x the residual scale, once WARM_UP frames gave one
    CLIP = 3.0
    WARM_UP = 3

    def __init__(self, memory: float, reg: float, info: float, t_min: float,
                 ratio: float) -> None:
        self.memory, self.reg = float(memory), float(reg)
        self.info, self.t_min, self.ratio = float(info), float(t_min), float(ratio)
        #: the last estimate: (c, information) (None before the first)
        self.last: tuple[float, float] | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the statistics and the previous frames (after a rescale of W or a watchdog
        reset: the next changes start from the new W)."""
        self._prev: tuple[np.ndarray, np.ndarray] | None = None
        self._dz: list[np.ndarray] = []
        self._vx = np.zeros((2, 2))
        self._vv = np.zeros((2, 2))
        self._ve = np.zeros(2)
        self._p: np.ndarray | None = None  # (a, b) after the last frame
        self._res = self._m = 0.0  # clipped residual energy and its count (scalars)
        self._frames = 0
        self._pending: float | None = None  # the last frame's estimate, when it qualified
        self.last = None

    def update(self, r: np.ndarray, z: np.ndarray, e: np.ndarray, rho: float) -> float | None:
        """Add one frame: r (N, dim) reference window, z (N, K) modelled control response,
        e (N, K) error e_w; rho, the loop gain in force. Return the estimate when it acts."""
        with np.errstate(all='ignore'):  # a diverged run overflows: no estimate then
            return self._update(r, z, e, rho)

    def _update(self, r: np.ndarray, z: np.ndarray, e: np.ndarray, rho: float) -> float | None:
        amp = harmonic_amplitudes(r, np.hstack((e, z)), self.reg)
        if amp is None:
            return None
        k = e.shape[1]
        big_e, big_z = amp[:, :k].ravel(), amp[:, k:].ravel()
        prev, self._prev = self._prev, (big_e, big_z)
        if prev is None:
            return None
        d_e = big_e - prev[0]
        self._dz = [*self._dz[-2:], big_z - prev[1]]
        if len(self._dz) < 3:
            return None
        x = np.stack((self._dz[2], self._dz[1]))  # regressors dZ_k, dZ_{k-1}
        v = np.stack((self._dz[1], self._dz[0]))  # instruments dZ_{k-1}, dZ_{k-2}
        lam = (1.0 - 1.0 / self.memory) ** len(r)
        # The residual scale, robustly: this frame's residual under the estimate before it,
        # clipped at CLIP^2 times the scale so far. The change itself is a jump of E that no
        # change of the control explains (as is a step of the disturbance); unclipped, it would
        # dominate the scale for the whole memory and hide the re-convergence that follows.
        if self._p is not None:
            eps = d_e - x.T @ self._p
            res = float(eps @ eps)
            if self._frames >= self.WARM_UP and self._m > 0.0:
                res = min(res, self.CLIP ** 2 * d_e.size * self._res / self._m)
            self._res = lam * self._res + res
            self._m = lam * self._m + d_e.size
        self._frames += 1
        for acc, inc in ((self._vx, v @ x.T), (self._vv, v @ v.T), (self._ve, v @ d_e)):
            acc *= lam
            acc += inc
        try:
            inv = np.linalg.inv(self._vx)
        except np.linalg.LinAlgError:
            return None
        self._p = p = inv @ self._ve
        c = float(p[0] + p[1])
        if not (math.isfinite(c) and self._m > 0.0):
            return None
        s2 = self._res / self._m
        var = s2 * float(np.sum(inv @ self._vv @ inv.T))  # 1^T cov 1, c = a + b
        info = 1.0 / var if var > 0.0 else math.inf
        self.last = (c, info)
        pending, self._pending = self._pending, None
        if (info * rho * rho >= self.info and 0.0 < c / rho < self.ratio
                and abs(rho - c) * math.sqrt(info) >= self.t_min):
            # two frames in a row, and the smaller of the two falls: the first informative
            # frame alone is one equation for two parameters (seen: 0.01 for a fall to 0.3)
            if pending is not None:
                return max(c, pending, key=lambda g: g / rho)
            self._pending = c
        return None


class LoopGainMeter:
    """Level meter of the loop gain along the control, from the disturbance measured at W = 0.

    Why: :class:`GainFallEstimator` finds a fall of the loop gain reliably but reads its size
    from the frame-to-frame changes, relative to S_hat: on the gearbox it reads 0.41 - 0.61
    after x 0.3, and the loop before the change ran at 1.3 - 1.6 times S_hat's gain along W
    (docs/ALGORITHM.md). What the W step was designed for is the gain the loop had; the fall
    to act on is the ratio of the gain after the change to that.

    The model, per frame: E, Z, the least-squares amplitudes on the reference window r of the
    error e_w and of the steady-state response Z of the frame's W through S_hat (the filtered
    references times W: the response W would give if it held, free of the frame's transient),
    obey E = P + g Z, with P the disturbance's amplitudes (measured as the mean of E over the
    frames at W = 0 before the first active one: the pre-identification) and g the loop gain
    along the control, g = <E - P, Z> / |Z|^2. The relation holds while P does: the frame is
    trusted when the part of E - P that g Z does not explain is at most ``RESIDUAL`` |P| (on
    the gearbox 0.2 - 0.35 in steady state, after gain changes and reversals; 1 - 70 after a
    speed step, which changes P) and |Z| >= ``MIN_CONTROL`` |P|. :meth:`fall` gives the
    mean of the last ``POST`` frames' g (two frames of 3.5 f_m periods alternate in their
    leakage) over the median of the frames ``REF`` back, both trusted, or None. It does not
    detect: it sizes a fall the estimator found (which acts ~7 frames after the change, so the
    reference frames precede it).
    """

    #: P: exponentially weighted mean of E over the idle frames, memory in frames
    P_MEMORY = 20.0
    #: idle frames needed before P is used
    MIN_IDLE = 10
    #: trusted frames: unexplained part of E - P at most RESIDUAL |P|, control >= MIN_CONTROL |P|
    RESIDUAL = 0.6
    MIN_CONTROL = 0.1
    #: the reference: frames REF[0] .. REF[1] - 1 back (at least REF_MIN trusted); the reading:
    #: the last POST frames (all trusted)
    REF = (15, 40)
    REF_MIN = 10
    POST = 4

    def __init__(self, reg: float) -> None:
        self.reg = float(reg)
        self._p = np.zeros(0)  # P, the disturbance's amplitudes
        self._p_norm = 0.0
        self._idle = 0  # idle frames in P
        self._active = False  # an active frame (W != 0) was seen: P is final
        self._gains: collections.deque[float] = collections.deque(maxlen=self.REF[1])

    @property
    def ready(self) -> bool:
        """P is measured (enough idle frames before the first active one)."""
        return self._idle >= self.MIN_IDLE and self._p_norm > 0.0

    def forget(self) -> None:
        """Forget the frames' gains (after a rescale acted on them); P is kept."""
        self._gains.clear()

    @property
    def settling(self) -> bool:
        """P is measured but the frames since the start of control or the last
        :meth:`forget` do not reach back to the reference yet."""
        return self.ready and len(self._gains) < self.REF[1]

    def update(self, r: np.ndarray, z: np.ndarray, e: np.ndarray, idle: bool) -> None:
        """Add one frame: r (N, dim) reference window, z (N, K) steady-state response of the
        frame's W through S_hat, e (N, K) error e_w; ``idle``: W was zero in the frame."""
        with np.errstate(all='ignore'):  # a diverged run overflows: no reading then
            self._update(r, z, e, idle)

    def _update(self, r: np.ndarray, z: np.ndarray, e: np.ndarray, idle: bool) -> None:
        amp = harmonic_amplitudes(r, np.hstack((e, z)), self.reg)
        if amp is None:
            return
        k = e.shape[1]
        big_e, big_z = amp[:, :k].ravel(), amp[:, k:].ravel()
        if idle and not self._active:
            a = 1.0 - 1.0 / self.P_MEMORY
            self._p = big_e.copy() if not self._idle else a * self._p + (1.0 - a) * big_e
            self._idle += 1
            self._p_norm = float(np.linalg.norm(self._p))
            return
        self._active = True
        if not self.ready:
            return
        zz = float(big_z @ big_z)
        d = big_e - self._p
        g = float(d @ big_z) / zz if zz > 0.0 else math.nan
        trusted = bool(math.isfinite(g)
                       and math.sqrt(zz) >= self.MIN_CONTROL * self._p_norm
                       and float(np.linalg.norm(d - g * big_z)) <= self.RESIDUAL * self._p_norm)
        self._gains.append(g if trusted else math.nan)

    def fall(self) -> float | None:
        """The loop gain of the last POST frames relative to the frames REF back (a ratio), or
        None without enough trusted frames."""
        gains = list(self._gains)
        if len(gains) < self.REF[1]:
            return None
        post = gains[-self.POST:]
        ref = [g for g in gains[:self.REF[1] - self.REF[0]] if math.isfinite(g)]
        if not all(math.isfinite(g) for g in post) or len(ref) < self.REF_MIN:
            return None
        g_ref = float(np.median(ref))
        return float(np.mean(post)) / g_ref if g_ref > 0.0 else None


def harmonic_amplitudes(r: np.ndarray, y: np.ndarray, reg: float) -> np.ndarray | None:
    """Least-squares amplitudes (dim, C) of the columns of y (N, C) on the reference window
    r (N, dim), ridge ``reg`` x tr(r^T r) / dim; None when singular or not finite."""
    g = r.T @ r
    g[np.diag_indices_from(g)] += reg * float(np.trace(g)) / r.shape[1] + 1e-300
    try:
        amp = np.linalg.solve(g, r.T @ y)
    except np.linalg.LinAlgError:
        return None
    return amp if np.all(np.isfinite(amp)) else None


def _line_window(ext: np.ndarray, taps: int, n: int) -> np.ndarray:
    """(n, C, taps) window of a kernel-form line ``ext`` (C, taps - 1 + n, history then the
    frame): [t, c, l] = ext[c, h + t - l], h = taps - 1 (a view)."""
    h = ext.shape[1] - n
    win = np.lib.stride_tricks.sliding_window_view(ext, taps, axis=1)
    return win[:, h - taps + 1:h - taps + 1 + n, ::-1].transpose(1, 0, 2)


@dataclass(frozen=True)
class ControlOutput:
    """The controller's outputs for one frame: y (N, J) to the actuators, q (N, K) = Q * x."""

    y: np.ndarray
    q: np.ndarray


def _control_output(y: np.ndarray, q: np.ndarray, _new=object.__new__) -> ControlOutput:
    """ControlOutput(y=y, q=q) without the frozen dataclass's __init__ (~1 us per frame: it
    sets each field through object.__setattr__); the same object."""
    out = _new(ControlOutput)
    d = out.__dict__
    d['y'] = y
    d['q'] = q
    return out


class AdaptiveController:
    """W(z) (and Q(z)) adapted frame by frame; see the module docstring for the equations."""

    def __init__(self, config: ControllerConfig, num_references: int, num_actuators: int,
                 num_errors: int, s_hat_taps: int, fixed_s_hat: np.ndarray | None = None,
                 fast: bool | None = None) -> None:
        """Build a controller at rest (W = 0, Q = 0).

        :param config: parameters (validated here).
        :param num_references: I.
        :param num_actuators: J.
        :param num_errors: K.
        :param s_hat_taps: L_s of the secondary-path estimates passed to :meth:`control`.
        :param fixed_s_hat: (K, J, L_s) estimate used when ``control`` gets none (fxlms).
        :param fast: use the compiled kernels (default: avc_common.kernels.ENABLED).
        """
        self.config = validate(config)
        kernels.coerce_scalars(self.config)  # ints in float fields -> floats (kernel types)
        self.i, self.j, self.k = num_references, num_actuators, num_errors
        # The model z^-D S_hat(z) is filtered as one FIR of D + L_s taps whose first D are zero
        # (D = s_hat_delay): the lines below are that long, control() pads the estimate.
        self._delay = int(config.s_hat_delay)
        self.taps_s = s_hat_taps + self._delay
        self._s_in_shape = (self.k, self.j, s_hat_taps)
        self._s_pad = np.zeros((self.k, self.j, self.taps_s)) if self._delay else None
        # order guard: the zero blocks of the frames whose drive is in the error (bulk delay)
        self._zero_hist: collections.deque[np.ndarray] = collections.deque()
        self._lag_frames = 0  # ... and how many frames before this one those are
        self.fixed_s_hat = None if fixed_s_hat is None else np.asarray(fixed_s_hat, dtype=float)
        if self.fixed_s_hat is not None and self.fixed_s_hat.shape != self._s_in_shape:
            raise ValueError(f'fixed_s_hat must have shape {self._s_in_shape}, '
                             f'got {self.fixed_s_hat.shape}')
        self.use_q = bool(config.method == 'modified')
        self._newton = config.w_step == 'newton'
        self.force_weight = 0.0  # the Newton step's weight of the drive power (newton_force_limit)
        self._y_peak = 0.0  # peak |y| of the frame last passed to control()
        self._step_peak = 0.0  # peak |y| the last Newton step would have given, not bounded
        self.order_guard = (OrderGuard(self.i, config.newton_block, config.order_guard,
                                       config.order_guard_hold, config.order_guard_freq_tol)
                            if self._newton and config.order_guard else None)
        if self._newton and (config.decentralized or config.normalized or config.leak_w):
            raise ValueError("w_step='newton' has its own normalisation and effort weight: it "
                             'takes neither decentralized, normalized nor leak_w')
        if config.passive_refs and (not self._newton or config.passive_refs >= self.i
                                    or config.passive_refs % config.newton_block):
            raise ValueError(f"passive_refs {config.passive_refs} needs w_step='newton', fewer "
                             f'than the {self.i} references and whole Newton blocks of '
                             f'{config.newton_block}')
        if config.decentralized and not self.i == self.j == self.k:
            raise ValueError('decentralized control needs I = J = K, got '
                             f'I={self.i}, J={self.j}, K={self.k}')
        eye = np.eye
        self._w_mask = (np.repeat(eye(self.j, self.i)[:, :, None], config.taps_w, axis=2)
                        if config.decentralized else None)
        self._q_mask = (np.repeat(eye(self.k, self.i)[:, :, None], config.taps_q, axis=2)
                        if config.decentralized else None)
        self.w = np.zeros((self.j, self.i, config.taps_w))  # (J, I, L_w)
        self.q = np.zeros((self.k, self.i, config.taps_q))  # (K, I, L_q)
        self._w2 = self.w.reshape(self.j, -1)  # views in the (row, channel x tap) layout of
        self._q2 = self.q.reshape(self.k, -1)  # the regressor windows, for single matmuls
        self._taps_x = max(config.taps_w, config.taps_q, self.taps_s)
        self._x_line = TapDelayLine(self.i, self._taps_x)
        # Filtered references, channels in (k, j, i) order so that the W gradient of a frame,
        # sum_n sum_k xf[k,j,i](n - l) eps_k(n), is one product e (N K) @ xf (N K, J I L_w).
        self._xf_line = TapDelayLine(self.k * self.j * self.i, config.taps_w)
        self._q_r = np.zeros((self.i * config.taps_q,) * 2)  # LS Q: weighted sum x x^T
        self._q_c = np.zeros((self.i * config.taps_q, self.k))  # ... and sum x t^T
        self._y_line = TapDelayLine(self.j, self.taps_s)  # y_j(n - l), for S_hat * y in q
        self._x_win: np.ndarray | None = None
        self.samples = 0
        self.fast = kernels.ENABLED if fast is None else fast
        # Kernel form: the x, y and filtered-x lines (avc_common.kernels "ext" layout).
        self._xe = np.zeros((self.i, self._taps_x - 1))
        self._ye = np.zeros((self.j, self.taps_s - 1))
        self._fe = np.zeros((self.k * self.j * self.i, config.taps_w - 1))
        self._rows_all = np.ones(self.j, dtype=bool)
        self._line_n = 0  # frame length the lines are sized for (y, q: these shapes)
        self._y_shape, self._q_shape = (0, self.j), (0, self.k)
        self._s_shape = (self.k, self.j, self.taps_s)
        self._decentralized = bool(config.decentralized)
        self._q_control = bool(config.q_control)
        self._modified = config.method == 'modified'
        self._q_kind = 0 if not self.use_q else 1 if config.q_method == 'ls' else 2
        self._pending_n = 0  # frame length passed to control() and not yet to update()
        if self.fast:
            kernels.warm_up()
        # Loop-gain tracking (LoopGainTracker): rho, the W step mu_w / rho, the events.
        self.loop_gain = 1.0
        self.gain_events: list[tuple[int, float]] = []  # (sample, rho) at each rescale
        self._tracker: LoopGainTracker | None = None
        self._s_y = np.zeros((0, self.k))  # S_hat * y of the frame (for the tracker)
        if config.gain_track:
            if not (self.use_q and config.q_control) or config.decentralized:
                raise ValueError('gain_track needs the modified method with q_control (its y '
                                 'line gives S_hat * y) and one common loop (not decentralized)')
            self._tracker = LoopGainTracker(self.i * config.taps_q, self.k,
                                            config.gain_track_memory, config.q_reg,
                                            config.gain_track_info, config.gain_track_t,
                                            config.gain_track_band)
        self._compensate = bool(config.delay_compensation)
        if self._compensate and not (self.use_q and config.q_control):
            raise ValueError('delay_compensation needs the modified method with q_control (its y '
                             'line gives S_hat * y)')
        self._fall: GainFallEstimator | None = None
        self._fall_hold_until = 0  # no fall acted on before this sample (after a rise)
        if config.gain_fall:
            if self._tracker is None:
                raise ValueError('gain_fall needs gain_track (it rescales W and the step as the '
                                 'tracker does)')
            self._fall = GainFallEstimator(config.gain_fall_memory, config.q_reg,
                                           config.gain_fall_info, config.gain_fall_t,
                                           config.gain_fall_ratio)
        # the size of a fall the estimator finds: LoopGainMeter, on the steady-state response
        # of each frame's W (self._z_w, computed before the W update)
        self._meter: LoopGainMeter | None = None
        self._z_w = np.zeros((0, self.k))
        self._w_idle = True
        if config.gain_fall and config.gain_fall_level:
            self._meter = LoopGainMeter(config.q_reg)
        # Identification gate and divergence watchdog (avc_common.supervisor).
        self.gated = bool(config.gate and config.method != 'fxlms')
        self.supervisor = IdentificationSupervisor(config.gate_ratio, config.gate_tau,
                                                   config.watchdog_factor, self.k,
                                                   config.decentralized, enabled=self.gated,
                                                   fast=self.fast)
        # Divergence watchdog without the gate (watchdog_ungated, docs/ALGORITHM.md): the state
        # [P_fast, P_ref, hold, started] in one array (one kernel argument); the W step scale.
        self.guarded = bool(config.watchdog_ungated and not self.gated
                            and config.watchdog_ref_factor > 0)
        self._guard = np.zeros(4)
        self._guard_fired = False  # it fired in the last frame
        self.mu_scale = 1.0  # the W step is mu_w mu_scale (/ rho)
        self.guard_resets = 0
        #: (sample, W step scale after it) at each reset of the ungated watchdog
        self.watchdog_events: list[tuple[int, float]] = []

    @property
    def resets(self) -> int:
        """Watchdog resets of W so far (the gated watchdog's and the ungated one's)."""
        return self.supervisor.resets + self.guard_resets

    @property
    def backoffs(self) -> int:
        """Resets of the ungated watchdog that lowered the W step (not yet at its floor)."""
        return sum(1 for i, (_, s) in enumerate(self.watchdog_events)
                   if s < (self.watchdog_events[i - 1][1] if i else 1.0))

    @property
    def gate_opened_at(self) -> list[int]:
        """Sample indices (end of frame) at which the identification gate opened."""
        return self.supervisor.opened_at

    def control(self, x: np.ndarray, s_hat: np.ndarray | None = None) -> ControlOutput:
        """Compute the frame's control y = W * x and q = Q * x; filter x by S_hat (Eq. 14).

        :param x: (N, I) reference samples of the frame.
        :param s_hat: (K, J, L_s) estimate in force for this frame (default: ``fixed_s_hat``).
        """
        if s_hat is None:
            s_hat = self.fixed_s_hat
            if s_hat is None:
                raise ValueError('control() needs s_hat: no fixed_s_hat was given')
        if self._s_pad is not None:
            s_hat = self._padded(s_hat)
        if self.fast:
            s_hat = kernels.as_input(s_hat)
            out = self._control_fast(kernels.as_input(x), s_hat)
            if self._newton and self.config.newton_force_limit:
                self._y_peak = float(np.max(np.abs(out.y), initial=0.0))
            if self._tracker is not None or self._compensate:
                # S_hat * y now: the caller may update its S_hat before update() (in place)
                self._s_y = kernels.fir_lines(s_hat, self._ye, len(x)).T
            return out
        cfg = self.config
        n = len(x)
        win = self._x_line.push(x)  # (N, I, L_x), win[n, i, l] = x_i(n - l)
        self._x_win = win
        y = self._taps(win, cfg.taps_w).reshape(n, -1) @ self._w2.T
        if self.use_q:
            q = self._taps(win, cfg.taps_q).reshape(n, -1) @ self._q2.T
            if cfg.q_control:
                # + S_hat * y: the modelled control contribution, so that Q only has to learn
                # the primary path (d = P * x), which does not move when W adapts.
                s_y = fir_apply(self._y_line.push(y), s_hat)
                q = q + s_y
                if self._tracker is not None or self._compensate:
                    self._s_y = s_y
        else:
            q = np.zeros((n, self.k))
        # xf[n, (k, j), i] = sum_l S_hat[k, j, l] x_i(n - l)
        xf = s_hat.reshape(self.k * self.j, -1) @ self._taps(win, self.taps_s).transpose(0, 2, 1)
        self._xf_line.push(xf.reshape(n, -1))
        if self._newton and cfg.newton_force_limit:
            self._y_peak = float(np.max(np.abs(y), initial=0.0))
        return ControlOutput(y=y, q=q)

    def _padded(self, s_hat: np.ndarray) -> np.ndarray:
        """The (K, J, L_s) estimate as the (K, J, D + L_s) model z^-D S_hat (first D taps 0)."""
        s_hat = np.asarray(s_hat, dtype=float)
        if s_hat.shape != self._s_in_shape:
            raise ValueError(f'control() needs s_hat {self._s_in_shape}, got {s_hat.shape}')
        pad = self._s_pad
        pad[:, :, self._delay:] = s_hat
        return pad

    def update(self, e: np.ndarray, e_w: np.ndarray, e_s: np.ndarray) -> None:
        """Adapt W (and Q) with the errors of the frame last passed to :meth:`control`.

        :param e: (N, K) raw error e (drives W in 'eriksson' and 'fxlms').
        :param e_w: (N, K) e - S_hat * v' (drives W in 'modified', Eq. 17).
        :param e_s: (N, K) e_w - q (drives Q in 'modified').
        """
        if self.fast:
            self._update_fast(e, e_w, e_s)
            return
        if self._x_win is None:
            raise RuntimeError('update() before control()')
        cfg = self.config
        n = len(e)
        start, self.samples = self.samples, self.samples + n
        if self._meter is not None:
            self._steady_response(self._xf_line.window())
        eps = e_w if cfg.method == 'modified' else e
        if self._compensate:
            eps = self._compensated(e_w, self._xf_line.window())
        zero = self._blocks_zero(n)  # before any reset: the W that made this frame
        rows = self._supervise(e, e_w, e_s) if self.gated else None
        gfire = self._guard_frame(start, e_w) if self.guarded else False
        if gfire:
            self.w[...] = 0.0  # the ungated watchdog: W reset, no update from this frame
        first = max(0, cfg.adapt_after - start)  # samples of the frame before adaptation
        if start + n > cfg.adapt_after and (rows is None or rows.any()) and not gfire:
            xf_win = self._xf_line.window()  # (N, K J I, L_w)
            if first:
                xf_win, eps = xf_win[first:], eps[first:]
            m = len(eps)
            xf2 = xf_win.reshape(m * self.k, -1)  # rows (n, k), columns (j, i, l)
        if rows is not None and self.supervisor.any_fired:
            self._w_was_reset()
        if (self._newton and start + n > cfg.adapt_after and (rows is None or rows.all())
                and not gfire):
            self._newton_step(xf2, eps, self._x_win[first:, :, 0], zero, e_w[first:])
        elif start + n > cfg.adapt_after and (rows is None or rows.any()) and not gfire:
            grad = eps.reshape(1, -1) @ xf2  # sum_n sum_k eps_k(n) xf[k,j,i](n - l)
            if self._w_mask is not None:
                grad *= self._w_mask.reshape(1, -1)
            grad = grad.reshape(self.j, -1)
            if rows is not None and not rows.all():
                grad *= rows[:, None]  # decentralised: only the loops whose gate is open
            mu = self._mu_w()
            if cfg.normalized:
                mu = mu / (cfg.norm_eps + float(np.vdot(xf2, xf2)) / m)
            if cfg.leak_w:
                leak = (1.0 - cfg.mu_w * cfg.leak_w) ** m
                if rows is None or rows.all():
                    self._w2 *= leak
                else:
                    self._w2[rows] *= leak
            self._w2 -= mu * grad
        if self.use_q and cfg.q_method == 'ls' and (gfire or (rows is not None
                                                               and self.supervisor.any_fired)):
            # The transient that fired the watchdog (t = e_s + Q*x followed -2 S*y of the wrong
            # control) is in the LS statistics and would stay in e_s for ~q_memory samples,
            # above the probe response: forget it and this frame; the next solve re-learns P
            # from the frames after the reset (~2 L_q samples). Q itself is kept until then.
            self._q_r[...] = 0.0
            self._q_c[...] = 0.0
        elif self.use_q:
            x2 = self._taps(self._x_win, cfg.taps_q).reshape(n, -1)
            if cfg.q_method == 'ls':
                self._update_q_ls(x2, e_s)
            else:
                grad_q = e_s.T @ x2  # (K, I L_q): sum_n e_s,k(n) x_i(n - l)
                if self._q_mask is not None:
                    grad_q *= self._q_mask.reshape(self.k, -1)
                mu = cfg.mu_q
                if cfg.normalize_q:
                    mu = mu / (cfg.norm_eps + float(np.vdot(x2, x2)) / n)
                if cfg.leak_q:
                    self._q2 *= (1.0 - cfg.mu_q * cfg.leak_q) ** n
                self._q2 += mu * grad_q
        if gfire:
            self._backoff()
        if self._tracker is not None:
            r = self._taps(self._x_win, cfg.taps_q).reshape(n, -1)
            self._track_gain(start, r, self._s_y, e_w)
        self._x_win = None

    def _blocks_zero(self, n: int) -> np.ndarray | None:
        """Whether W is zero in each Newton block (order guard), else None: in this frame and,
        with the bulk delay D (s_hat_delay), in the ceil(D / n) frames before it, whose drive
        is in this frame's error."""
        if self.order_guard is None:
            return None
        g, b = self.order_guard.groups, self.config.newton_block
        w = np.pad(self.w, ((0, 0), (0, g * b - self.i), (0, 0)))
        zero = ~np.any(w.reshape(self.j, g, -1) != 0.0, axis=(0, 2))
        if not self._delay:
            return zero
        self._zero_hist.append(zero)
        self._lag_frames = -(-self._delay // max(n, 1))
        while len(self._zero_hist) > self._lag_frames + 1:
            self._zero_hist.popleft()
        return np.logical_and.reduce(list(self._zero_hist))

    def _w_was_reset(self) -> None:
        """The gate's watchdog reset W: the force limit's and the order guard's histories no
        longer apply."""
        self.force_weight = 0.0
        self._step_peak = 0.0
        if self.order_guard is not None:
            self.order_guard.reset()

    def _compensated(self, e_w: np.ndarray, xf_win: np.ndarray) -> np.ndarray:
        """The error of the present W (delay_compensation): e_w - S_hat * y + W * x', with
        x' the frame's (N, K J I, L_w) filtered-reference window."""
        return e_w - self._s_y + self._w_response(xf_win)

    def _newton_step(self, xf2: np.ndarray, eps: np.ndarray, x: np.ndarray,
                     zero: np.ndarray | None, e_obs: np.ndarray) -> None:
        """W <- W - mu dW with the Newton direction of the frame (anc_controller.newton):
        xf2 (m K, J I L_w) the filtered-reference rows, eps (m, K) the error W adapts on,
        x (m, I) the references, zero the blocks whose W made this frame without control and
        e_obs (m, K) the error measured (order guard)."""
        cfg = self.config
        if cfg.newton_force_limit:
            floor = max(cfg.newton_reg, FORCE_WEIGHT_FLOOR)
            if max(self._y_peak, self._step_peak) > cfg.newton_force_limit:
                self.force_weight = min(max(self.force_weight * 2.0, floor), 1e12)
            else:
                self.force_weight *= 0.8
                if self.force_weight < floor:
                    self.force_weight = 0.0
        power = np.einsum('ni,ni->i', x, x) / max(len(x), 1)
        reg = cfg.newton_reg if cfg.newton_reg else 1e-12
        act = self.i - cfg.passive_refs  # the channels W may use (passive_refs: Q's only)
        lw = self.w.shape[2]
        xf2 = xf2.reshape(len(xf2), self.j, self.i, lw)[:, :, :act, :].reshape(len(xf2), -1)
        step = newton_direction(xf2, eps, self.w[:, :act, :].reshape(self.j, -1), power[:act],
                                (self.j, act, lw), cfg.newton_block, reg, self.force_weight)
        if step is not None:
            delta = -self._mu_w() * step.reshape(self.j, act, -1)
            if cfg.newton_force_limit and self.w.shape[2] == 1:
                # the frame's drive with the new W stays at the force limit (peak bound): the
                # part of the step that would take it beyond is not taken; the force weight
                # above still sees the whole step's peak and moves W to the cheaper orders
                y_old = x[:, :act] @ self.w[:, :act, 0].T
                dy = x[:, :act] @ delta[:, :, 0].T
                self._step_peak = float(np.max(np.abs(y_old + dy), initial=0.0))
                delta *= peak_bounded_fraction(y_old, dy, cfg.newton_force_limit)
            self.w[:, :act, :] += delta
        if self.order_guard is not None and zero is not None:
            off = self.order_guard.observe(x, e_obs, zero, self.samples, self._lag_frames)
            if off.any():
                cols = np.repeat(off, cfg.newton_block)[:self.i]
                self.w[:, cols, :] = 0.0

    def _guard_frame(self, start: int, e_w: np.ndarray) -> bool:
        """The ungated divergence watchdog on this frame (before the W update): True when it
        fires. From the first frame with control samples (W = 0 throughout it) on::

            P_fast <- a P_fast + (1 - a) mean e_w^2,  a = (1 - 1/watchdog_tau)^N
            fire when P_fast > watchdog_ref_factor P_ref (or not finite), not in the hold-off
            P_ref  <- b P_ref + (1 - b) mean e_w^2,  b = (1 - 1/watchdog_memory)^N, unless it
                      fired or holds

        both initialised with the first frame's power. On a fire P_fast restarts at P_ref and
        the watchdog holds for N + L_s samples (the plant's response to the discarded control).
        """
        self._guard_fired = False
        cfg = self.config
        n = len(e_w)
        if start + n <= cfg.adapt_after:
            return False
        g = self._guard
        p = float(np.vdot(e_w, e_w)) / e_w.size
        fire = False
        if g[3] == 0.0:
            g[0] = g[1] = p
            g[3] = 1.0
            return False
        a = (1.0 - 1.0 / cfg.watchdog_tau) ** n
        g[0] = a * g[0] + (1.0 - a) * p
        if g[2] <= 0.0 and not g[0] <= cfg.watchdog_ref_factor * g[1]:
            fire = True
            g[0] = g[1]
            g[2] = float(n + self.taps_s)
        elif g[2] <= 0.0:
            b = (1.0 - 1.0 / cfg.watchdog_memory) ** n
            g[1] = b * g[1] + (1.0 - b) * p
        g[2] = max(0.0, g[2] - n)
        self._guard_fired = fire
        return fire

    def _backoff(self) -> None:
        """After an ungated watchdog reset (W is zero): count it, lower the W step."""
        cfg = self.config
        self.guard_resets += 1
        self.mu_scale = max(self.mu_scale * cfg.watchdog_backoff, cfg.watchdog_mu_floor)
        self.watchdog_events.append((self.samples, self.mu_scale))

    def _mu_w(self) -> float:
        """The W step: mu_w, times the ungated watchdog's back-off, divided by the tracked loop
        gain (``gain_track``)."""
        mu = self.config.mu_w
        if self.mu_scale != 1.0:
            mu = mu * self.mu_scale
        return mu / self.loop_gain if self.loop_gain != 1.0 else mu

    def _track_gain(self, start: int, r: np.ndarray, s_y: np.ndarray, e_w: np.ndarray) -> None:
        """Feed the frame to the loop-gain tracker and the fall estimator (after the W and Q
        updates: a rescale acts from the next frame on, in both forms). Only frames wholly in
        the control phase, from L_s samples after its start (the response to the
        pre-identification's probe has passed then), while W adapts; a watchdog reset forgets
        the statistics. A rise or reversal takes precedence over a fall in the same frame."""
        sup = self.supervisor
        fall, meter = self._fall, self._meter
        if meter is not None:
            meter.update(r, self._z_w, e_w, self._w_idle)
        if (self.gated and sup.any_fired) or self._guard_fired:
            self._tracker.reset()
            if fall is not None:
                fall.reset()
            return
        if start < self.config.adapt_after + self.taps_s or (self.gated and not sup.any_open):
            return
        c = None
        if fall is not None:
            if self.samples - len(r) < self._fall_hold_until:
                fall.reset()  # after a rise: the ringing loop is no measurement of a fall
            else:
                c = fall.update(r, s_y, e_w, self.loop_gain)
        rho = self._tracker.update(r, s_y, e_w)
        if rho is not None:
            self._rescale(rho)
            if fall is not None:
                fall.reset()
                self._fall_hold_until = self.samples + round(self.config.gain_fall_hold)
        elif c is not None:
            c = self._size_fall(c)
            if c is not None:
                # a single step falls at most 10x; the next frames' estimate may take it further
                self._rescale(math.copysign(max(abs(c), 0.1 * abs(self.loop_gain)), c))
            fall.reset()

    def _size_fall(self, c: float) -> float | None:
        """The loop gain to rescale to after the fall estimate found one at c: the level
        meter's ratio times rho when it has one (None: it finds no fall, or it is still
        settling after the start of control or a rescale, whose frames are no reference);
        c itself without a meter or without trusted frames (after a change of P)."""
        meter = self._meter
        if meter is None:
            return c
        if meter.settling:
            return None
        ratio = meter.fall()
        if ratio is None:
            return c
        if not 0.0 < ratio < self.config.gain_fall_ratio:
            return None
        return self.loop_gain * ratio

    def _steady_response(self, xf: np.ndarray) -> None:
        """Before the W update: self._z_w (N, K), the response the frame's W gives through
        S_hat if it held (sum over j, i, l of W[j, i, l] xf[k, j, i](n - l)), and whether W
        was zero, for the level meter. ``xf``: the frame's (N, K J I, L_w) filtered-reference
        window."""
        self._z_w = self._w_response(xf)
        self._w_idle = not np.any(self.w)

    def _w_response(self, xf: np.ndarray) -> np.ndarray:
        """(N, K): sum over j, i, l of W[j, i, l] xf[k, j, i](n - l), the response of the
        present W through S_hat, from the frame's (N, K J I, L_w) filtered-reference window."""
        n_ji = self.j * self.i
        xf4 = xf.reshape(len(xf), self.k, n_ji, -1)
        return np.einsum('nkcl,cl->nk', xf4, self.w.reshape(n_ji, -1))

    def _rescale(self, rho: float) -> None:
        """The loop gain is now rho: W was designed for the old one, and y / rho_new * rho_old
        gives the same S * y again; the W step becomes mu_w / rho."""
        rho = math.copysign(min(max(abs(rho), 1e-3), 1e3), rho)  # a dead actuator: bounded
        self.w *= self.loop_gain / rho
        self.loop_gain = self._tracker.rho = rho
        self.gain_events.append((self.samples, rho))
        if self._meter is not None:
            self._meter.forget()  # the gains before it are no reference for the next fall

    def _control_fast(self, x: np.ndarray, s_hat: np.ndarray) -> ControlOutput:
        """control() by the kernels (same arithmetic as the numpy form)."""
        n = len(x)
        if x.shape[1] != self.i or s_hat.shape != self._s_shape:
            raise ValueError(f'control() needs x (N, {self.i}) and s_hat {self._s_shape}, '
                             f'got {x.shape}, {s_hat.shape}')
        if n != self._line_n:  # frame length changed: resize the lines (history kept)
            self._xe = kernels.fit_line(self._xe, self._taps_x - 1, n)
            self._ye = kernels.fit_line(self._ye, self.taps_s - 1, n)
            self._fe = kernels.fit_line(self._fe, self.config.taps_w - 1, n)
            self._line_n, self._y_shape, self._q_shape = n, (n, self.j), (n, self.k)
        y, q = np.empty(self._y_shape), np.empty(self._q_shape)
        kernels.control_frame(x, s_hat, self.w, self.q, self._xe, self._ye, self._fe,
                              self.use_q, self._q_control, y, q)
        self._pending_n = n
        return _control_output(y, q)

    def _update_fast(self, e: np.ndarray, e_w: np.ndarray, e_s: np.ndarray) -> None:
        """update() by the kernels (same arithmetic as the numpy form)."""
        if not self._pending_n:
            raise RuntimeError('update() before control()')
        cfg = self.config
        n = len(e)
        if n != self._pending_n:
            raise ValueError(f'update() got {n} samples, control() {self._pending_n}')
        as_input = kernels.as_input
        e, e_w, e_s = as_input(e), as_input(e_w), as_input(e_s)
        start, self.samples = self.samples, self.samples + n
        first = cfg.adapt_after - start  # samples of the frame before adaptation (>= 0)
        if first < 0:
            first = 0
        sup = self.supervisor
        # Leakage factors as the numpy form computes them (Python float powers). Config
        # scalars go straight in (kernels.coerce_scalars made the float fields floats).
        leak_w = (1.0 - cfg.mu_w * cfg.leak_w) ** (n - first) if cfg.leak_w else 1.0
        leak_q = (1.0 - cfg.mu_q * cfg.leak_q) ** n if cfg.leak_q else 1.0
        guarded = self.guarded
        if self._meter is not None:
            self._steady_response(_line_window(self._fe, cfg.taps_w, n))
        eps = e_w if self._modified else e
        if self._compensate:
            eps = self._compensated(e_w, _line_window(self._fe, cfg.taps_w, n))
        newton = self._newton and start + n > cfg.adapt_after
        if newton:  # the frame's windows before the kernel moves the lines on
            xf2 = _line_window(self._fe, cfg.taps_w, n)[first:].reshape((n - first) * self.k, -1)
            x_now = _line_window(self._xe, 1, n)[first:, :, 0].copy()
            zero = self._blocks_zero(n)  # before the kernel's resets: the W of this frame
        fires, starts, gfire = kernels.controller_update(
            e, e_w, e_s, eps, self.gated, sup._state, sup._flags,
            (1.0 - 1.0 / sup.tau) ** n if self.gated else 1.0, sup.ratio,
            sup.watchdog_factor, self._decentralized, self.w, self._fe,
            start + n > cfg.adapt_after, first, self._mu_w(), cfg.normalized,
            cfg.norm_eps, leak_w, self._q_kind, self.q, self._q_r, self._q_c, self._xe,
            (1.0 - 1.0 / cfg.q_memory) ** n, cfg.q_reg, cfg.mu_q, cfg.normalize_q, leak_q,
            guarded, self._guard, (1.0 - 1.0 / cfg.watchdog_tau) ** n if guarded else 1.0,
            (1.0 - 1.0 / cfg.watchdog_memory) ** n if guarded else 1.0,
            cfg.watchdog_ref_factor, float(n + self.taps_s), not self._newton)
        if self.gated:
            sup.record(n, fires, starts)
        if self.gated and sup.any_fired:
            self._w_was_reset()
        if newton and not gfire and (not self.gated or sup._flags[0, 0]):
            self._newton_step(xf2, eps[first:], x_now, zero, e_w[first:])
        self._guard_fired = gfire
        if gfire:
            self._backoff()
        if self._tracker is not None:
            r = _line_window(self._xe, cfg.taps_q, n)  # r[t, i L_q + l] = x_i(t - l)
            self._track_gain(start, r.reshape(n, -1), self._s_y, e_w)
        self._pending_n = 0

    def _update_q_ls(self, x2: np.ndarray, e_s: np.ndarray) -> None:
        """Q by exponentially weighted, regularised least squares on the target t = e_s + Q*x.

        R <- lam^N R + sum_n x(n) x(n)^T,  r <- lam^N r + sum_n x(n) t(n)^T,
        Q^T = (R + delta I)^-1 r,  delta = q_reg tr(R) / (I L_q) + 1e-12,
        lam = 1 - 1/q_memory. Converges in ~2 L_q samples whatever the eigenvalue spread of
        the reference (tones + broadband), yet absorbs only ~dim/q_memory of the probe.
        """
        cfg = self.config
        n = len(x2)
        t = e_s + x2 @ self._q2.T  # (N, K): e_w minus the S_hat * y part, the LS target
        lam = (1.0 - 1.0 / cfg.q_memory) ** n
        self._q_r *= lam
        self._q_r += x2.T @ x2
        self._q_c *= lam
        self._q_c += x2.T @ t
        if self._q_mask is None:
            r = self._q_r
            delta = cfg.q_reg * float(np.trace(r)) / len(r) + 1e-12
            self._q2[...] = np.linalg.solve(r + delta * np.eye(len(r)), self._q_c).T
        else:
            taps = cfg.taps_q
            for k in range(self.k):
                sl = slice(k * taps, (k + 1) * taps)  # columns of reference i = k
                r = self._q_r[sl, sl]
                delta = cfg.q_reg * float(np.trace(r)) / taps + 1e-12
                self._q2[k, sl] = np.linalg.solve(r + delta * np.eye(taps), self._q_c[sl, k])

    def _supervise(self, e: np.ndarray, e_w: np.ndarray, e_s: np.ndarray) -> np.ndarray:
        """Run the gate / watchdog on this frame; reset W where it fired; return the W rows
        (J,) that may adapt in this frame."""
        sup = self.supervisor
        opened = sup.update(e, e_w, e_s)
        fire = sup.fired
        if sup.any_fired:
            # Reset W where it fired. The Q coefficients are kept (with q_control they model
            # the primary path), its LS statistics are forgotten in update().
            if self.config.decentralized:
                self.w[fire] = 0.0  # W_jj of the loops j = k whose watchdog fired
            else:
                self.w[...] = 0.0
        if self.config.decentralized:
            return opened
        return self._rows_all if opened[0] else ~self._rows_all

    def _taps(self, win: np.ndarray, taps: int) -> np.ndarray:
        """The first ``taps`` lags of a regressor window (no copy when all of them)."""
        return win if taps == self._taps_x else win[:, :, :taps]

    def skip_update(self) -> None:
        """Free-running graphs: the errors of the frame last passed to :meth:`control` never
        came (lost, or the identifier restarted). W and Q are not adapted for it; the signal
        lines stay as they are (the next frame continues them)."""
        self._x_win = None
        self._pending_n = 0

    def restart_lines(self) -> None:
        """Free-running graphs: the references are not contiguous (a gap, a restarted plant
        side). The delay lines restart from zero, as at the start of a run, so that no filter
        output mixes two unrelated signal histories; W, Q and the gate / watchdog state are
        kept (the same rig, the same paths: control resumes at once)."""
        self.skip_update()
        for line in (self._x_line, self._xf_line, self._y_line):
            line.clear()
        for ext in (self._xe, self._ye, self._fe):
            ext[...] = 0.0

    @property
    def w_norm(self) -> float:
        """Frobenius norm of all control filters, ||W|| (inf once W has overflowed: the
        caller's divergence test reads it)."""
        with np.errstate(over='ignore'):
            return float(np.sqrt(np.sum(self.w * self.w)))
