"""QoS profiles of the Gearbox AVC topic contract (DESIGN.md §5).

* :data:`LOCKSTEP`: frames of the lock-step loop. Reliable, volatile, keep last
  :data:`LOCKSTEP_DEPTH`. In lock-step at most one or two frames per topic are in flight between
  the nodes (nothing is published before its inputs arrived), but a recorder or a tap is not in
  that loop: a reliable writer drops a sample from its history when newer ones push it out,
  acknowledged or not (DESIGN.md §8), so the depth is what a lagging recorder may fall behind
  (1000 frames) without losing one; the joins detect gaps.
* :data:`LOCKSTEP_PUB`: the publishers of those frames: the same, but transient local, so that a
  recorder or tap whose own side of a match completes late (discovery is not symmetric: the
  plant may already count the tap's reader, and start, while the tap has not yet matched the
  plant's writer) still gets the frames sent before, up to :data:`LOCKSTEP_DEPTH`. The nodes'
  readers stay volatile (:data:`LOCKSTEP`, compatible), so a node never receives history.
* :data:`ESTIMATE`: the secondary-path estimate. Reliable + transient local, depth 1: a late
  joiner (a monitor, the controller at start) gets the estimate in force.
* :data:`ESTIMATE_PUB`: the estimate's publisher: the same with depth :data:`LOCKSTEP_DEPTH`,
  so that a recorder gets every estimate even when it lags (a reader of depth 1, the
  controller, still gets only the one in force when it joins late).
* :data:`CLOCK`: the plant's ``/clock``: reliable, volatile, depth :data:`LOCKSTEP_DEPTH` (a
  recorder that lags gets every tick; best-effort readers such as rclpy's time source match).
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

LOCKSTEP_PUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LOCKSTEP_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
ESTIMATE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Free-running controller: the estimate reader is volatile. A restarted controller would
#: otherwise get the writer's whole history (up to 1000 estimates of K J L_s doubles) before the
#: live ones, seconds of replay; the identifier publishes a new estimate every frame anyway.
ESTIMATE_FREE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)

ESTIMATE_PUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LOCKSTEP_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LOCKSTEP_DEPTH,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
SENSOR = qos_profile_sensor_data

RECORDER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORDER_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

MONITOR = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)

#: Profiles by name, for parameters such as ``frame_qos: 'lockstep' | 'sensor'``.
PROFILES = {'lockstep': LOCKSTEP, 'lockstep_pub': LOCKSTEP_PUB, 'estimate': ESTIMATE,
            'estimate_free': ESTIMATE_FREE,
            'estimate_pub': ESTIMATE_PUB, 'sensor': SENSOR, 'recorder': RECORDER,
            'monitor': MONITOR}
