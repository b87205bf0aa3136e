"""The peak-force-bounded least-squares forces (avc_bringup.bounded_forces), on random families
of paths and lines, and the bounded limit of avc_bringup.limit."""

from __future__ import annotations

import numpy as np
import pytest

from avc_bringup import bounded_forces as bf
from avc_bringup import limit


def _case(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random 2 x 2 paths (gains spread over two decades, any phase) and lines at 3-12 orders."""
    rng = np.random.default_rng(seed)
    h = int(rng.integers(3, 13))
    gain = 10.0 ** rng.uniform(-2.0, 0.0, h)
    S = gain[:, None, None] * (rng.standard_normal((h, 2, 2))
                               + 1j * rng.standard_normal((h, 2, 2)))
    D = rng.standard_normal((h, 2)) + 1j * rng.standard_normal((h, 2))
    orders = np.sort(rng.choice(np.arange(1, 25), h, replace=False)).astype(float)
    return S, D, orders


def _residual(S: np.ndarray, D: np.ndarray, U: np.ndarray) -> float:
    return float(np.sum(np.abs(D + np.einsum('hkj,hj->hk', S, U)) ** 2))


def _tikhonov(S: np.ndarray, D: np.ndarray, lam: float) -> np.ndarray:
    return np.stack([-np.linalg.solve(s.conj().T @ s + lam * np.eye(2), s.conj().T @ d)
                     for s, d in zip(S, D, strict=True)])


def _tikhonov_at_peak(S: np.ndarray, D: np.ndarray, orders: np.ndarray,
                      u_max: float) -> np.ndarray:
    """The uniform force weight whose optimum peaks at u_max (bisection)."""
    lo, hi = 1e-12, 1e6
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if bf.peak_force(_tikhonov(S, D, mid), orders).max() > u_max \
            else (lo, mid)
    return _tikhonov(S, D, hi)


@pytest.mark.parametrize('seed', range(12))
def test_the_bounded_optimum_on_random_cases(seed: int) -> None:
    """Within the bound, and no worse than the two obvious feasible
    answers: the least-squares forces scaled into the bound and the uniform force weight that
    meets it."""
    S, D, orders = _case(seed)
    zero = np.zeros((len(orders), 2), dtype=complex)
    free = bf.bounded_step(S, D, zero, orders, 1e12)
    assert _residual(S, D, free) < 1e-18 * _residual(S, D, zero)  # loose bound: cancelled
    u_max = 0.4 * float(bf.peak_force(free, orders).max())
    U = bf.bounded_step(S, D, zero, orders, u_max)
    assert bf.peak_force(U, orders).max() <= u_max * (1.0 + 1e-6)
    inner = u_max * np.cos(np.pi / bf.GRID_PER_ORDER)  # the bound the grid guarantees
    scaled = free * (inner / float(bf.peak_force(free, orders).max()))
    tik = _tikhonov_at_peak(S, D, orders, inner)
    assert _residual(S, D, U) <= 1.001 * min(_residual(S, D, scaled), _residual(S, D, tik))
    assert _residual(S, D, U) < _residual(S, D, zero)


def test_a_step_from_the_optimum_stays_there() -> None:
    """The bounded iteration's fixed point: from U* with its own lines, the step returns U*."""
    S, D, orders = _case(3)
    zero = np.zeros((len(orders), 2), dtype=complex)
    u_max = 0.5 * float(bf.peak_force(bf.bounded_step(S, D, zero, orders, 1e12), orders).max())
    U = bf.bounded_step(S, D, zero, orders, u_max)
    E = D + np.einsum('hkj,hj->hk', S, U)
    again = bf.bounded_step(S, E, U, orders, u_max)
    assert _residual(S, D, again) == pytest.approx(_residual(S, D, U), rel=1e-4)


def test_conversions_and_bad_input() -> None:
    U = np.array([[1 + 2j, -3j], [0.5, 4 - 1j]])
    np.testing.assert_allclose(bf.to_complex(bf.to_real(U)), U)
    # one order of amplitude 2 at phase 0 and nothing else: the peak is 2
    assert bf.peak_force(np.array([[2.0 + 0j]]), np.array([1.0]))[0] == pytest.approx(2.0)
    S, D, orders = _case(0)
    zero = np.zeros((len(orders), 2), dtype=complex)
    with pytest.raises(ValueError, match='u_max must be > 0'):
        bf.bounded_step(S, D, zero, orders, 0.0)
    with pytest.raises(ValueError, match='shapes disagree'):
        bf.bounded_step(S, D[:-1], zero, orders, 1.0)


def test_the_bounded_limit_of_weak_actuators() -> None:
    """500 rpm, force constant x 0.3: the least-squares forces are ~330 N, above the 200 N
    drive; bounded to 200 N the linear limit keeps most of the attenuation (measured 17.1 /
    16.0 dB against 18.0 / 19.9 dB unbounded)."""
    free = limit.harmonic_limit(500.0, actuator_gain=0.3, simulate=False)
    assert max(free.peak_force_n) > 300.0 and free.saturated
    bounded = limit.harmonic_limit(500.0, actuator_gain=0.3, force_limit_n=200.0,
                                   simulate=False)
    assert max(bounded.peak_force_n) <= 200.0
    assert bounded.force_limit_n == 200.0 and bounded.actuator_gain == 0.3
    assert all(12.0 < b < f for b, f in zip(bounded.limit_db, free.limit_db, strict=True))
    with pytest.raises(ValueError, match='actuator_gain'):
        limit.harmonic_limit(500.0, actuator_gain=0.0)
    with pytest.raises(ValueError, match='force_limit_n'):
        limit.harmonic_limit(500.0, force_limit_n=-1.0)
