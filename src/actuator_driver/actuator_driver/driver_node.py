"""The driver node: control + probe -> safe actuator drive (actuator_driver.drive.DriveCore).

For each frame k, when ``anc/control`` [k] (J + K channels: y then q) and ``spid/probe`` [k]
(J channels) are both there, it publishes ``actuator/drive`` [k] = limit(y + v'). Counters of
clipped samples and stopped non-finite frames are on /diagnostics and monitor/*.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from actuator_driver.drive import DriveConfig, DriveCore
from avc_common.config import param
from avc_common.frames import encode_frame
from avc_common.node_base import AvcNode, run_node
from avc_common.qos import LOCKSTEP
from avc_interfaces.msg import SignalFrame


@dataclass
class DriverNodeConfig:
    """Graph-level parameters of the driver node."""

    frame_size: int = param(100, 'samples per frame N', lo=1, hi=1000, read_only=True)
    fs: float = param(10_000.0, 'sample rate [Hz]', lo=1.0, hi=1e6, read_only=True)
    num_actuators: int = param(1, 'actuators J', lo=1, hi=64, read_only=True)
    num_errors: int = param(1, 'error sensors K (anc/control carries J + K channels)', lo=1,
                            hi=64, read_only=True)
    drive_subscribers: int = param(1, 'subscribers of actuator/drive to wait for (the plant)',
                                   lo=0, hi=100, read_only=True)
    match_timeout_s: float = param(30.0, 'wall time to wait for the peers before failing [s]',
                                   lo=0.1, hi=3600.0, read_only=True)
    monitor_decimation: int = param(10, 'frames per monitor/* sample', lo=1, hi=1_000_000)


class DriverNode(AvcNode):
    """DriveCore between anc/control, spid/probe and actuator/drive."""

    def __init__(self) -> None:
        super().__init__('driver')
        self.cfg = cfg = self.declare_config(DriverNodeConfig, on_change=self._on_change)
        self.monitor_decimation = cfg.monitor_decimation
        self.core = DriveCore(self.declare_config(DriveConfig), cfg.num_actuators)
        self.n, self.fs, self.j = cfg.frame_size, cfg.fs, cfg.num_actuators
        self._names = [f'u{i}' for i in range(self.j)]
        self.join = self.make_join('drive', frame_size=self.n, fs=self.fs)
        self.join.add_input('control', self.j + cfg.num_errors).add_input('probe', self.j)
        self.pub_drive = self.create_publisher(SignalFrame, 'actuator/drive', LOCKSTEP)
        sub_c = self.create_subscription(SignalFrame, 'anc/control', self._on_control, LOCKSTEP)
        sub_p = self.create_subscription(SignalFrame, 'spid/probe', self._on_probe, LOCKSTEP)
        self._pending: list[tuple[int, dict[str, Any]]] = []
        self.wait_for_peers({'actuator/drive subscribers': (self.pub_drive.get_subscription_count,
                                                            cfg.drive_subscribers),
                             # both sides of every match (see the controller node)
                             'anc/control publishers': (sub_c.get_publisher_count, 1),
                             'spid/probe publishers': (sub_p.get_publisher_count, 1)},
                            cfg.match_timeout_s, lambda: self._drive([]))

    def _on_change(self, name: str, value: Any) -> None:
        if name == 'monitor_decimation':
            self.monitor_decimation = value

    def _on_control(self, msg: SignalFrame) -> None:
        self._drive(self.join.offer('control', msg))

    def _on_probe(self, msg: SignalFrame) -> None:
        self._drive(self.join.offer('probe', msg))

    def _drive(self, done: list[tuple[int, dict[str, Any]]]) -> None:
        self._pending.extend(done)
        if not self.peers_ready:
            return
        done, self._pending = self._pending, []
        for k0, frames in done:
            # contiguous copies of the channel slices: the cores' matrix products then sum in the
            # same order as the in-process pipeline's (bit-identical results)
            y = np.array(frames['control'].data[:, :self.j])
            u = self.core.drive(y, frames['probe'].data)
            self.pub_drive.publish(encode_frame(u, k0, self.fs, self._names))
            self.counters['frames'] += 1
            self.monitor({'clipped_samples': self.core.counters.clipped_samples},
                         self.core.counters.frames)

    def diagnostic_values(self) -> dict[str, Any]:
        """The node's counters plus the drive core's (frames, clipped, non-finite)."""
        values = super().diagnostic_values()
        counters = asdict(self.core.counters)
        counters.update(counters.pop('extra'))
        values.update({f'drive/{k}': v for k, v in counters.items()})
        return values


def main(args: list[str] | None = None) -> None:
    """Entry point ``driver_node``."""
    sys.exit(run_node(DriverNode, args))
