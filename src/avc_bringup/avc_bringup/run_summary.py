"""The result of a launched run, from the nodes' own summaries (no rclpy).

Every node started by ``./avc launch`` writes its summary into the run's log folder at exit
(avc_common.node_base.write_summary, ``AVC_SUMMARY_DIR``): exit status, diagnostic level and
values, the ERROR messages it reported; the plant side (plant node or hardware bridge) also
the last ``SUMMARY_WINDOW_S`` of e and d and the run's extremes (avc_common.run_tail). This
module turns them into the figures the launcher prints and into its exit status.

Figures (the sign of the whole project: attenuation in dB = 10 log10(P_d / P_e), positive =
reduced): the overall attenuation per error sensor over the run's last 0.5 s; for a gearbox
the attenuation of every controlled order there (:func:`avc_bringup.spectra.harmonic_table`, as
the demo's table); whether the loop diverged (avc_bringup.metrics.diverged's rule on the whole
run: a non-finite error, or |e| > 1000 max |d|; or it ran away against the drive limit,
avc_common.runaway, from the driver's ``drive/at_limit_tail`` and the controller's
``w_growth_tail``); refused and missed frames; the driver's state.
A rig without a disturbance model has no d: its attenuation is not known and not claimed.

Exit status (:func:`exit_status`), the first that applies:

* a node's own non-zero status (it failed; the launcher stops the others);
* :data:`EXIT_ERRORS` (3): a node reported an ERROR (a refused parameter, a fault of the
  driver, an E-stop), or a node wrote no summary (it did not end normally);
* :data:`EXIT_DIVERGED` (4): the loop diverged;
* :data:`EXIT_NO_CONTROL` (5): a graph with a controller whose overall attenuation is below
  :data:`NO_CONTROL_DB` at every sensor: it ran, and did not control;
* 0 otherwise.

The last two are :func:`outcome`, which the in-process commands (simulate, demo, replay
--drive-plant) use too: the same codes and words everywhere.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avc_bringup import metrics, spectra
from avc_common.runaway import runaway

EXIT_ERRORS = 3
EXIT_DIVERGED = 4
EXIT_NO_CONTROL = 5
#: The demo: it controlled, below the acceptance figures it prints.
EXIT_NOT_MET = 6
#: Below this overall attenuation [dB] at every sensor, a controlled run "did not control".
NO_CONTROL_DB = 1.0


@dataclass
class RunSummary:
    """What the nodes said about a run (module docstring)."""

    nodes: dict[str, dict[str, Any]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)  # nodes that wrote no summary
    has_controller: bool = False
    overall_db: list[float] | None = None  # per error sensor, last 0.5 s
    orders: list[dict[str, Any]] = field(default_factory=list)
    f_m_hz: float | None = None
    diverged: bool = False
    ran_away: bool = False  # diverged against the drive limit (avc_common.runaway)
    window_s: float = 0.0

    @property
    def errors(self) -> list[tuple[str, str]]:
        """(node, message) of every ERROR a node reported, and of the driver's ERROR state."""
        out = [(name, msg) for name, doc in self.nodes.items() for msg in doc.get('errors', ())]
        out += [(name, f"ended with diagnostic level ERROR ({doc.get('message', '')})")
                for name, doc in self.nodes.items()
                if doc.get('level') == 'ERROR' and not doc.get('errors')]
        return out

    def counter(self, suffix: str = '', contains: str = '') -> int:
        """The sum over the nodes of every numeric diagnostic value whose name ends with
        ``suffix`` and contains ``contains``."""
        total = 0
        for doc in self.nodes.values():
            for key, value in doc.get('values', {}).items():
                if key.endswith(suffix) and contains in key and isinstance(value, (int, float)):
                    total += int(value)
        return total

    @property
    def controlled(self) -> bool | None:
        """False if a controller ran and the attenuation is below NO_CONTROL_DB everywhere;
        None when it is not known (no d, or no controller)."""
        if not self.has_controller or self.overall_db is None:
            return None
        return any(v >= NO_CONTROL_DB for v in self.overall_db)


def read_summary(folder: str | Path, node_names: list[str],
                 controllers: list[str] = ()) -> RunSummary:
    """The summary of the run whose nodes wrote into ``folder``."""
    folder = Path(folder)
    out = RunSummary(has_controller=bool(controllers))
    for name in node_names:
        path = folder / f'{name}.json'
        try:
            out.nodes[name] = json.loads(path.read_text())
        except (OSError, ValueError):
            out.missing.append(name)
    for tail_path in sorted(folder.glob('*.tail.npz')):
        with np.load(tail_path) as tail:
            _read_tail(out, {k: tail[k] for k in tail.files})
        break  # one plant side
    return out


def _runaway(out: RunSummary, e: np.ndarray, d: np.ndarray) -> bool:
    """The runaway rule on the plant side's window and the driver's and controller's figures of
    it (diagnostic values ``drive/at_limit_tail``, ``w_growth_tail``); False without them."""
    at_limit = [doc['values']['drive/at_limit_tail'] for doc in out.nodes.values()
                if isinstance(doc.get('values', {}).get('drive/at_limit_tail'), (int, float))]
    growth = [doc['values']['w_growth_tail'] for doc in out.nodes.values()
              if isinstance(doc.get('values', {}).get('w_growth_tail'), (int, float, str))]
    if not at_limit or not growth or not len(e):
        return False
    return runaway(float(np.mean(e * e)), float(np.mean(d * d)), max(at_limit),
                   max(float(g) for g in growth))


def _read_tail(out: RunSummary, tail: dict[str, np.ndarray]) -> None:
    e, fs = tail['e'], float(tail['fs'])
    nonfinite = int(tail['nonfinite'])
    max_e, max_d = float(tail['max_abs_e']), float(tail['max_abs_d'])
    out.window_s = len(e) / fs if fs else 0.0
    if 'd' not in tail:
        out.diverged = nonfinite > 0
        return
    d = tail['d']
    out.diverged = nonfinite > 0 or (max_d > 0 and max_e > metrics.DIVERGENCE_FACTOR * max_d)
    if not out.diverged and _runaway(out, e, d):
        out.diverged = out.ran_away = True
    if out.diverged or not len(e):
        return
    p_e, p_d = np.mean(e * e, axis=0), np.mean(d * d, axis=0)
    out.overall_db = [float(10.0 * math.log10(pd / pe)) if pe > 0 and pd > 0 else float('nan')
                      for pd, pe in zip(p_d, p_e, strict=True)]
    if 'f_m_hz' in tail and 'orders' in tail and len(tail['orders']):
        out.f_m_hz = float(tail['f_m_hz'])
        orders = [int(h) for h in tail['orders']]
        rows = spectra.harmonic_table(e, d, fs, out.f_m_hz, orders, out.window_s)
        out.orders = [{'order': h, 'f_hz': h * out.f_m_hz,
                       'attenuation_db': [r.attenuation_db for r in row]}
                      for h, row in zip(orders, rows, strict=True)]


def exit_status(summary: RunSummary, node_status: int) -> tuple[int, str]:
    """(exit status, the reason in one line); see the module docstring."""
    if node_status:
        return node_status, f'a node failed with status {node_status}'
    if summary.missing:
        return EXIT_ERRORS, f'no run summary from {", ".join(summary.missing)} (did not end ' \
                            'normally)'
    if summary.errors:
        node, msg = summary.errors[0]
        more = f' (and {len(summary.errors) - 1} more)' if len(summary.errors) > 1 else ''
        return EXIT_ERRORS, f'{node} reported an ERROR: {msg}{more}'
    if summary.ran_away:
        return EXIT_DIVERGED, ('the loop diverged against the drive limit (in the last '
                               f'{summary.window_s:.1f} s the error above the uncontrolled one, '
                               'the drive at its limit, ||W|| still growing)')
    return outcome(summary.diverged, summary.overall_db if summary.has_controller else None,
                   'run complete')


def outcome(diverged: bool, attenuation_db: Sequence[float] | None,
            done: str = 'controlled') -> tuple[int, str]:
    """(exit status, reason) of a controlled run that ended normally: the one rule of every
    command (launch, simulate, demo, replay --drive-plant).

    :param diverged: the run diverged (metrics.diverged or metrics.ran_away).
    :param attenuation_db: the overall attenuation per error sensor [dB, positive = reduced],
        None if not known (no d, no controller): then it is not judged.
    :param done: the reason when neither applies.
    """
    if diverged:
        return EXIT_DIVERGED, ('the loop diverged (a non-finite error, |e| > 1000 max |d|, or '
                               'running away against the drive limit)')
    if attenuation_db is not None and len(attenuation_db) and \
            all(v < NO_CONTROL_DB for v in attenuation_db):
        att = ' / '.join(f'{v:.1f}'.replace('-0.0', '0.0') for v in attenuation_db)
        return EXIT_NO_CONTROL, (f'did not control: overall attenuation {att} dB (< '
                                 f'{NO_CONTROL_DB:g} dB at every sensor)')
    return 0, done


def format_summary(summary: RunSummary) -> list[str]:
    """The summary's lines (overall first, then the orders, frames, driver)."""
    lines = []
    w = f'last {summary.window_s:.1f} s'
    if summary.diverged:
        lines.append('overall attenuation: n/a, the loop DIVERGED')
    elif summary.overall_db is not None:
        att = ' / '.join(f'{v:.1f}' for v in summary.overall_db)
        lines.append(f'overall attenuation ({w}, sensors {"/".join(_sensors(summary))}): {att} '
                     'dB (positive = reduced)')
    else:
        lines.append('overall attenuation: not known (no disturbance reference d on this plant '
                     'side)')
    if summary.orders:
        worst = min(summary.orders, key=lambda o: min(o['attenuation_db']))
        lines.append(f'orders at f_m = {summary.f_m_hz:.1f} Hz ({w}), attenuation [dB] per '
                     f'sensor; worst: order {worst["order"]} at {worst["f_hz"]:.0f} Hz')
        lines += ['  ' + '  '.join(f'{o["order"]:>2}: ' + '/'.join(f'{a:.0f}' for a in
                                                              o['attenuation_db'])
                                   for o in summary.orders[i:i + 6])
                  for i in range(0, len(summary.orders), 6)]
    refused = summary.counter(contains='/refused/')  # the joins' refusals, every reason
    lines.append(f'frames: missed {summary.counter("missed_frames")}, refused {refused}, '
                 f'updates lost {summary.counter("updates_lost")}; watchdog resets of W '
                 f'{summary.counter("watchdog_resets")}')
    driver = summary.nodes.get('driver', {}).get('values', {})
    if driver:
        lines.append(f'driver: state {driver.get("drive/state", "?")}, clipped samples '
                     f'{driver.get("drive/clipped_samples", 0)}, non-finite frames '
                     f'{driver.get("drive/nonfinite_frames", 0)}')
    return lines


def _sensors(summary: RunSummary) -> list[str]:
    k = len(summary.overall_db or ())
    return ['s3', 's4'] if summary.f_m_hz is not None and k == 2 else [f'e{c}' for c in range(k)]


__all__ = ['EXIT_DIVERGED', 'EXIT_ERRORS', 'EXIT_NOT_MET', 'EXIT_NO_CONTROL', 'NO_CONTROL_DB',
           'RunSummary', 'exit_status', 'format_summary', 'outcome', 'read_summary']
