"""The free-running controller against a plant side that publishes reference[k+1] with error[k].

The test process plays the plant node in ``mode: free`` and the identifier for a controller
started by its installed executable with ``free_running`` and ``reference_leads`` (what the
launcher sets for that graph), and checks the three rules that keep such a loop on time
(anc_controller.controller_node):

* it waits for the update of frame k before controlling reference[k+1], from the first frame;
* an estimate valid after the awaited frame with no error_w for it (the identifier did not
  identify that frame) ends the wait at once;
* with two references queued and the update still missing, only the newest is controlled: the
  older one's drive is already past due.

And against the bridge's order (reference[k] with error[k]): one late update does not make the
controller wait from then on, and a dead identifier does not halve the control rate
(anc_controller.update_wait).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from avc_bringup.launcher import resolve_executable
from avc_common.frames import encode_frame, encode_secondary_path
from test.conftest import write_params

N = 10
FS = 10_000.0


class FakePlantSide:
    """The test process as the plant side and the identifier of a controller started by its
    installed executable (free-running, ``reference_leads`` as given)."""

    def __init__(self, ros, procs, tmp_path, reference_leads: bool) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile

        from avc_common.qos import ESTIMATE_PUB, LOCKSTEP, LOCKSTEP_PUB
        from avc_interfaces.msg import SecondaryPath, SignalFrame

        self.ros, self.procs = ros, procs
        params = write_params(tmp_path / 'controller.yaml', {
            'frame_size': N, 'control_subscribers': 1, 'match_timeout_s': 60.0,
            'free_running': True, 'reference_leads': reference_leads})
        self.proc = procs.start('controller', [
            str(resolve_executable('anc_controller', 'controller_node')), '--ros-args',
            '--params-file', str(params)])
        node = ros.node('leading_plant' if reference_leads else 'bridge_side')
        self.pubs = {t: node.create_publisher(cls, t, qos) for t, cls, qos in (
            ('plant/reference', SignalFrame, LOCKSTEP_PUB),
            ('spid/error_w', SignalFrame, LOCKSTEP_PUB),
            ('spid/estimate', SecondaryPath, ESTIMATE_PUB))}
        self.controls: list[int] = []
        node.create_subscription(SignalFrame, 'anc/control',
                                 lambda m: self.controls.append(int(m.first_sample) // N),
                                 LOCKSTEP)
        self.diags: list[dict[str, str]] = []
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: self.diags.extend(
            {kv.key: kv.value for kv in s.values} for s in m.status
            if s.hardware_id == 'controller'), QoSProfile(depth=50))
        ros.spin_until(lambda: (all(p.get_subscription_count() for p in self.pubs.values())
                                and node.count_publishers('anc/control'))
                       or self.proc.poll() is not None, 60, 'the controller to match')
        assert self.proc.poll() is None, procs.log('controller')
        self.x = np.sin(2 * np.pi * 500 * np.arange(200 * N) / FS)[:, None]
        self.s_hat = np.full((1, 1, 32), 0.01)

    def reference(self, k: int) -> None:
        self.pubs['plant/reference'].publish(
            encode_frame(self.x[k * N:(k + 1) * N], k * N, FS))

    def error_w(self, k: int) -> None:
        self.pubs['spid/error_w'].publish(encode_frame(np.full((N, 3), 0.1), k * N, FS))

    def estimate(self, valid_from_frame: int) -> None:
        self.pubs['spid/estimate'].publish(
            encode_secondary_path(self.s_hat, valid_from_frame * N, FS))

    def controlled(self, want: list[int], what: str) -> None:
        self.ros.spin_until(lambda: len(self.controls) >= len(want)
                            or self.proc.poll() is not None, 20, what)
        assert self.controls == want, (self.controls, self.procs.log('controller')[-2000:])


@pytest.mark.timeout(120)
def test_free_running_controller_keeps_a_leading_reference_source_on_time(ros, procs,
                                                                          tmp_path) -> None:
    side = FakePlantSide(ros, procs, tmp_path, reference_leads=True)
    proc, controls, diags = side.proc, side.controls, side.diags
    reference, error_w, estimate, controlled = (side.reference, side.error_w, side.estimate,
                                                side.controlled)

    estimate(0)
    reference(0)
    controlled([0], 'control of frame 0')
    # tick 0: error[0] with reference[1]; the controller waits for the update of frame 0
    reference(1)
    quiet_until = time.monotonic() + 0.5  # (a controller that did not wait answers in ~1 ms)
    ros.spin_until(lambda: time.monotonic() > quiet_until or len(controls) > 1, 5)
    assert controls == [0], 'reference[1] was controlled before the update of frame 0 came'
    error_w(0)
    estimate(1)
    controlled([0, 1], 'control of frame 1 after the update of frame 0')
    # tick 1: the identifier does not identify frame 1 (no error_w) but says it is done with it
    reference(2)
    estimate(2)
    controlled([0, 1, 2], 'control of frame 2 once the estimate valid from frame 2 came')
    # ticks 2 and 3 with no update: reference[3]'s drive is past due once reference[4] is here
    reference(3)
    reference(4)
    controlled([0, 1, 2, 4], 'control of the newest reference only')
    ros.spin_until(lambda: proc.poll() is not None or (
        diags and int(diags[-1].get('references_dropped', 0)) >= 1), 10, 'the diagnostics')
    assert proc.poll() is None, procs.log('controller')
    assert int(diags[-1]['updates_lost']) == 2, diags[-1]  # frames 1 and 2
    assert controls == [0, 1, 2, 4]


@pytest.mark.timeout(120)
def test_a_late_update_then_a_dead_identifier_still_controls_every_frame(ros, procs,
                                                                          tmp_path) -> None:
    """The bridge's order (reference[k] with error[k]): one update that comes after its next
    reference (a busy host) must not make the controller wait for updates from then on. It
    did: when the identifier then died, only every other reference was controlled (the wait
    ended at the second one; seen in a fault run: the driver re-aligned every other frame)."""
    side = FakePlantSide(ros, procs, tmp_path, reference_leads=False)
    side.estimate(0)
    side.reference(0)
    side.controlled([0], 'control of frame 0')
    side.reference(1)  # the update of frame 0 is not there yet: frame 1 is controlled at once
    side.controlled([0, 1], 'control of frame 1 without waiting')
    side.error_w(0)  # late once (after reference[1]): counted, not a reason to wait
    # the identifier dies: references only, each sent once the one before was controlled (a
    # controller that waits for the update never controls the next one: the wait is ended only
    # by a second queued reference)
    for k in range(2, 12):
        side.reference(k)
        side.controlled(list(range(k + 1)), f'control of frame {k}, no update coming')
    side.ros.spin_until(lambda: (side.diags and int(side.diags[-1].get('updates_lost', 0)) >= 10)
                        or side.proc.poll() is not None, 10, 'the diagnostics')
    assert side.diags[-1]['updates_trail'] == 'False', side.diags[-1]
