"""The free-running marking of the launcher and the fault figures of avc_bringup.faults."""

from __future__ import annotations

from avc_bringup.faults import N, Row, analyse, tap_gaps
from avc_bringup.launcher import apply_overrides, load_graph


def _free(graph) -> dict[str, object]:
    return {n.name: n.parameters.get('free_running') for n in graph.nodes}


def test_free_running_is_set_for_the_bridge_and_plant_mode_free_only() -> None:
    g = load_graph('fir-benchmark-rig')
    apply_overrides(g)
    assert set(_free(g).values()) == {None}  # lock-step: untouched (bit-identical)
    g = load_graph('fir-benchmark-rig')
    apply_overrides(g, plant='hardware', backend='loopback')
    assert _free(g) == {'plant': None, 'controller': True, 'identifier': True, 'driver': True}
    g = load_graph('fir-benchmark-rig')
    apply_overrides(g, ['plant.mode=free', 'driver.free_running=false'])
    assert _free(g) == {'plant': None, 'controller': True, 'identifier': True, 'driver': False}


class _Log:
    def __init__(self, rows: list[Row]) -> None:
        self.rows = rows

    def read(self) -> list[Row]:
        return self.rows


def test_analyse_times_the_safe_drive_and_the_recovery() -> None:
    rows, t = [], 0.0
    for m in range(60):  # frame m: error, disturbance, output (zero from frame 30 to 39)
        t = m * 0.01
        zero = 30 <= m < 40
        rows += [Row('plant/error', m * N, t, 1.0, 1.0 if zero or m < 5 else 1e-3, True),
                 Row('plant/disturbance', m * N, t, 1.0, 1.0, True),
                 Row('bridge/output', m * N, t + 0.001, 0.0 if zero else 1.0, 1.0, True)]
    r = analyse(_Log(rows), t_fault=0.255, t_restore=0.395, t_end=t)
    assert r['k_fault'] == 25 * N
    assert abs(r['time_to_safe_s'] - 5 * N / 10_000.0) < 1e-12  # zero from frame 30
    assert r['uncontrolled_frames'] == 14  # frames 26 .. 39
    assert r['nonfinite_frames'] == 0 and r['tap_gaps'] == 0
    assert r['recovered_s'] is not None and r['recovered_s'] < 0.02
    assert tap_gaps([Row('plant/error', k * N, 0.0, 0, 0, True) for k in (0, 1, 4, 0, 1)],
                    'plant/error') == 2
