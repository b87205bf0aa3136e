"""How the controller adapts to a rig's I/O delay (pure; no rclpy).

Through a DAQ the drive computed from frame k acts during frame k + d (d >= 2: the backend's
buffers, docs/HARDWARE.md). Three things follow, and :func:`rig_adaptation` returns them as
ControllerConfig fields, for the launcher (a graph swapped to the hardware bridge) and for the
in-process pipeline (``RunConfig.io_delay_frames``) alike:

* the model of the secondary path is z^-D S_hat(z), D = d N (``s_hat_delay``; the identifier
  gets the same): S_hat's taps cover the path, not the buffering;
* W adapts on the error of its present value (``delay_compensation``, the modified FxLMS of
  Bjarnason), so that with an accurate S_hat the delay is out of the adaptation loop;
* the W step keeps the margin it has without the delay against the stability bound of a
  first-order loop delayed by d frames: x[k+1] = x[k] - g x[k-d] is stable for
  g < 2 sin(pi / (2 (2 d + 1))) (2 for d = 0, 0.62 for d = 2), so mu_w is scaled by that
  bound over 2 (0.31 for d = 2, 0.22 for d = 3, 0.17 for d = 4), for the LMS and the Newton
  step alike. The compensation removes the delay only from what S_hat models: while S_hat is
  coarse (the first frames of an online identification, a changed path), and wherever it is
  wrong (the gearbox's orders in the anti-alias roll-off, |S| ~300 x below its level, where
  S_hat is 2-7 x off), the loop is a delayed one.

Measured in process (FIR benchmark, N = 100, mu_w = 0.01, 3 s): without any of this the
2-frame delay gives -3.8 dB (S_hat's 32 taps cannot reach the path); with the delay modelled
and compensated but the step unscaled, 0.005 and 0.01 still diverge while S_hat is coarse
(Delta S about -6 dB when the gate opens); scaled (0.0031 for d = 2), the error reaches the
numerical floor (245 dB) within 1.5-2 s for d = 2, 3, 4. Gearbox (random speeds 500-1500 rpm,
d = 2-4, bench/rig_delay.py): with the Newton step only capped at half the bound (0.2 kept),
5 of 22 draws fell more than 3 dB below lock-step, two of them amplified (W at 3.5 x its
lock-step norm within 16 frames, S_hat within 1.5 % at the controlled orders); scaled (and
with the order guard aware of the delay, AdaptiveController), 70 of 71 within 3 dB
(docs/HARDWARE.md). The price is the convergence: 2.0 s instead of 0.6 s at 500 rpm for d = 2.
"""

from __future__ import annotations

import math
from typing import Any

from anc_controller.fxlms import ControllerConfig


def delayed_gain_bound(delay_frames: int) -> float:
    """The stable gain of x[k+1] = x[k] - g x[k-d]: 2 sin(pi / (2 (2 d + 1)))."""
    if delay_frames < 0:
        raise ValueError(f'delay_frames must be >= 0, got {delay_frames}')
    return 2.0 * math.sin(math.pi / (2 * (2 * delay_frames + 1)))


def rig_adaptation(config: ControllerConfig, delay_frames: int, frame: int) -> dict[str, Any]:
    """The ControllerConfig fields (name -> value) that adapt ``config`` to an I/O delay of
    ``delay_frames`` frames of ``frame`` samples (module docstring); {} for no delay."""
    if not delay_frames:
        return {}
    out: dict[str, Any] = {'s_hat_delay': int(delay_frames) * int(frame)}
    if config.method == 'modified' and config.q_control:
        out['delay_compensation'] = True
    out['mu_w'] = config.mu_w * delayed_gain_bound(delay_frames) / 2
    return out


__all__ = ['delayed_gain_bound', 'rig_adaptation']
