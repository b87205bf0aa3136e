"""What a plant-side node keeps of a run for its end-of-run summary (pure numpy, no rclpy).

The plant node and the hardware bridge push every error frame e (and the disturbance d where a
model knows it) into a :class:`RunTail`. It keeps the last ``keep`` samples of both (the window
the summary's attenuation is measured over), the largest |e| and |d| of the whole run and the
count of non-finite error samples (the project's divergence rule, avc_bringup.metrics.diverged:
|e| > 1000 max |d|, or a non-finite e). At the end the node saves it with the facts the summary
needs (the mesh frequency and the controlled orders of a gearbox) as one ``.npz`` file, which
the launcher reads (avc_bringup.run_summary). Nothing is kept per frame beyond the window.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

#: The window of the end-of-run attenuation [s] (the demo's: each segment's last 0.5 s).
SUMMARY_WINDOW_S = 0.5
#: Environment variable: the folder of the run summary files (avc_common.node_base.write_summary).
SUMMARY_ENV = 'AVC_SUMMARY_DIR'


class RunTail:
    """The last samples of e and d of a run, and its extremes (module docstring)."""

    def __init__(self, channels: int, keep: int) -> None:
        if channels < 1 or keep < 1:
            raise ValueError(f'RunTail needs channels >= 1 and keep >= 1, got {channels}, {keep}')
        self.keep = int(keep)
        self._e = np.zeros((0, channels))
        self._d: np.ndarray | None = np.zeros((0, channels))
        self.max_abs_e = self.max_abs_d = 0.0
        self.nonfinite = 0
        self.samples = 0

    def push(self, e: np.ndarray, d: np.ndarray | None) -> None:
        """One frame of e (N, K) and d (N, K) or None (a rig: no disturbance reference)."""
        e = np.asarray(e, dtype=float)
        finite = np.isfinite(e)
        bad = int(e.size - np.count_nonzero(finite))
        self.nonfinite += bad
        if e.size:
            self.max_abs_e = max(self.max_abs_e, float(np.max(np.abs(e[finite]), initial=0.0)))
        self._e = np.concatenate((self._e, e))[-self.keep:]
        if d is None:
            self._d = None
        elif self._d is not None:
            d = np.asarray(d, dtype=float)
            self.max_abs_d = max(self.max_abs_d, float(np.max(np.abs(d), initial=0.0)))
            self._d = np.concatenate((self._d, d))[-self.keep:]
        self.samples += len(e)

    def save(self, path: str | Path, fs: float, **meta: Any) -> None:
        """Write the window and the extremes (plus ``meta``: scalars or sequences) as .npz."""
        arrays: dict[str, Any] = {'e': self._e, 'fs': float(fs), 'samples': self.samples,
                                  'max_abs_e': self.max_abs_e, 'max_abs_d': self.max_abs_d,
                                  'nonfinite': self.nonfinite}
        if self._d is not None:
            arrays['d'] = self._d
        arrays.update({k: np.asarray(v) for k, v in meta.items() if v is not None})
        np.savez(Path(path), **arrays)


def plant_facts(plant: Any) -> dict[str, Any]:
    """The summary's facts of a plant core: a gearbox's mesh frequency and the orders of its
    reference below its cut-off (the controlled ones); {} for a plant without them."""
    f_m = getattr(plant, 'mesh_frequency', None)
    harmonics = getattr(plant, 'harmonics', None)
    if f_m is None or not harmonics:
        return {}
    cutoff = getattr(plant, 'order_cutoff_hz', None)
    orders = [int(h) for h in harmonics if cutoff is None or h * f_m < cutoff]
    return {'f_m_hz': float(f_m), 'orders': orders}


__all__ = ['SUMMARY_ENV', 'SUMMARY_WINDOW_S', 'RunTail', 'plant_facts']
