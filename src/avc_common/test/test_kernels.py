"""The compiled kernels of avc_common.kernels against numpy (building blocks)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from avc_common import kernels
from avc_common.fir import TapDelayLine, fir_apply
from avc_common.supervisor import IdentificationSupervisor

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason='numba kernels disabled')


def test_lines_give_the_tap_delay_windows():
    rng = np.random.default_rng(0)
    taps, c = 6, 3
    line = TapDelayLine(c, taps)
    ext = np.zeros((c, taps - 1))
    h = rng.standard_normal((2, c, taps))
    for n in (1, 4, 4, 9, 1, 2):
        frame = rng.standard_normal((n, c))
        win = line.push(frame)
        ext = kernels.fit_line(ext, taps - 1, n)
        kernels.shift_in(ext, frame)
        hist = taps - 1
        rebuilt = np.stack([[ext[ch, hist + t - np.arange(taps)] for ch in range(c)]
                            for t in range(n)])
        np.testing.assert_array_equal(rebuilt, win)
        np.testing.assert_allclose(kernels.fir_lines(h, ext, n).T, fir_apply(win, h),
                                   rtol=0, atol=1e-13)


@pytest.mark.parametrize('dim', [1, 5, 32, 63, 64])
def test_cholesky_solve(dim):
    rng = np.random.default_rng(dim)
    a = rng.standard_normal((dim, dim + 3))
    a = a @ a.T + 1e-3 * np.eye(dim)
    b = rng.standard_normal((dim, 2))
    x = kernels.spd_solve(np.triu(a), b)  # only the upper triangle is read
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9, atol=0)
    assert np.all(np.isnan(kernels.spd_solve(-np.eye(dim), b)))  # not positive definite


def test_regularised_solve_and_its_lu_fallback():
    rng = np.random.default_rng(2)
    r = rng.standard_normal((8, 8))
    r = r @ r.T
    c = rng.standard_normal((8, 2))
    delta = 1e-3 * np.trace(r) / 8 + 1e-12
    np.testing.assert_allclose(kernels._regularised_solve(r, c, 1e-3),
                               np.linalg.solve(r + delta * np.eye(8), c), rtol=1e-10)
    r_bad = np.diag([1.0, -2.0, 3.0])  # indefinite: Cholesky fails, LU solves it
    c3 = c[:3]
    np.testing.assert_allclose(kernels._regularised_solve(r_bad, c3, 0.0),
                               np.linalg.solve(r_bad + 1e-12 * np.eye(3), c3), rtol=1e-12)


@pytest.mark.parametrize('n', [1, 3, 40])
def test_frame_gram(n):
    rng = np.random.default_rng(n)
    ni, lq = 2, 7
    xe = rng.standard_normal((ni, 9 + n))
    x2 = kernels._windows(xe, n, lq)
    np.testing.assert_allclose(kernels._frame_gram(xe, n, lq), x2.T @ x2, rtol=0, atol=1e-12)


@pytest.mark.parametrize('decentralized', [False, True])
def test_supervisor_kernel_equals_the_numpy_form(decentralized):
    rng = np.random.default_rng(5)
    fast = IdentificationSupervisor(0.5, 4, 1.2, 2, decentralized, fast=True)
    ref = IdentificationSupervisor(0.5, 4, 1.2, 2, decentralized, fast=False)
    for f in range(300):
        n = 1 + f % 7
        e = rng.standard_normal((n, 2)) * (1 + (f // 40) % 3)
        e_w = e - 0.5 * rng.standard_normal((n, 2))
        e_s = e_w * rng.uniform(0.2, 1.5)
        np.testing.assert_array_equal(fast.update(e, e_w, e_s), ref.update(e, e_w, e_s))
        np.testing.assert_array_equal(fast.fired, ref.fired)
        np.testing.assert_array_equal(fast.started, ref.started)
        assert (fast.any_open, fast.any_fired) == (bool(ref.open.any()), bool(ref.fired.any()))
        np.testing.assert_allclose(fast.p_w, ref.p_w, rtol=1e-12)
    assert fast.resets == ref.resets > 0
    assert fast.opened_at == ref.opened_at


def test_coerce_scalars():
    @dataclasses.dataclass
    class Cfg:
        a: float = 1.0
        b: bool = False
        c: int = 3

    cfg = Cfg(a=2, b=1, c=4)  # type: ignore[arg-type]
    kernels.coerce_scalars(cfg)
    assert type(cfg.a) is float and cfg.a == 2.0
    assert cfg.b is True
    assert type(cfg.c) is int


def test_as_input_copies_only_when_needed():
    a = np.zeros((3, 2))
    assert kernels.as_input(a) is a
    ro = np.zeros((3, 2))
    ro.setflags(write=False)
    assert kernels.as_input(ro).flags.writeable
    assert kernels.as_input(np.zeros((3, 4))[:, ::2]).flags.c_contiguous
