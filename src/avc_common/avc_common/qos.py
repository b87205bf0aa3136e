"""QoS profiles of the Gearbox AVC topic contract (DESIGN.md §5).

* :data:`LOCKSTEP`: frames of the lock-step loop. Reliable, volatile, keep last
  :data:`LOCKSTEP_DEPTH`. In lock-step at most one or two frames per topic are in flight between
  the nodes (nothing is published before its inputs arrived), but a recorder or a tap is not in
  that loop: a reliable writer drops a sample from its history when newer ones push it out,
  acknowledged or not (DESIGN.md §8), so the depth is what a lagging recorder may fall behind
  (1000 frames) without losing one; the joins detect gaps.
* :data:`ESTIMATE`: the secondary-path estimate. Reliable + transient local, depth 1: a late
  joiner (a monitor, the controller at start) gets the estimate in force.
* :data:`SENSOR`: raw hardware taps (best effort, keep last 5: rclpy's SensorData profile).
* :data:`RECORDER`: the bag recorder's subscriptions. Reliable, keep last :data:`RECORDER_DEPTH`
  (>= 1000: nothing lost at 10 kHz in the measurement of DESIGN.md §8).
* :data:`MONITOR`: decimated scalars and diagnostics (rclpy's default: reliable, depth 10).
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

LOCKSTEP_DEPTH = 1000
RECORDER_DEPTH = 1000

LOCKSTEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LOCKSTEP_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

ESTIMATE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)

SENSOR = qos_profile_sensor_data

RECORDER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORDER_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

MONITOR = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)

#: Profiles by name, for parameters such as ``frame_qos: 'lockstep' | 'sensor'``.
PROFILES = {'lockstep': LOCKSTEP, 'estimate': ESTIMATE, 'sensor': SENSOR, 'recorder': RECORDER,
            'monitor': MONITOR}
