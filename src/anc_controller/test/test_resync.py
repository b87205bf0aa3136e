"""The controller core's free-running helpers: restart_lines and skip_update (issue 7)."""

from __future__ import annotations

import numpy as np
import pytest

from anc_controller.fxlms import AdaptiveController, ControllerConfig


@pytest.mark.parametrize('fast', [False, True])
def test_restart_lines_is_a_fresh_start_with_w_kept(fast: bool) -> None:
    """After restart_lines the next frames equal those of a new controller holding the same W
    (and Q): no history of the signal before the discontinuity is left in any line."""
    rng = np.random.default_rng(1)
    s_hat = 0.3 * rng.standard_normal((1, 1, 16))
    cfg = ControllerConfig(gate=False, mu_w=0.01)
    old = AdaptiveController(cfg, 1, 1, 1, 16, fast=fast)
    for _ in range(5):
        x = rng.standard_normal((50, 1))
        old.control(x, s_hat)
        e = rng.standard_normal((50, 1))
        old.update(e, e, e)
    old.control(rng.standard_normal((50, 1)), s_hat)  # its update never comes
    old.restart_lines()
    new = AdaptiveController(cfg, 1, 1, 1, 16, fast=fast)
    new.w[...] = old.w
    new.q[...] = old.q
    x = rng.standard_normal((50, 1))
    a, b = old.control(x, s_hat), new.control(x, s_hat)
    assert np.allclose(a.y, b.y, rtol=0, atol=1e-12) and np.any(a.y != 0)
    w = old.w.copy()
    old.skip_update()  # a lost update: W not adapted, the next control() is allowed
    assert np.array_equal(old.w, w)
    old.control(x, s_hat)
