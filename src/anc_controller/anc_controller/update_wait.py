"""Free-running: whether the controller waits for an update before it controls the next frame.

A free-running plant side publishes either reference[k] with error[k] (the hardware bridge: the
update of frame k, which goes plant -> identifier -> controller, normally arrives before
reference[k + 1]) or reference[k + 1] with error[k] (the plant node in ``mode: free``: the
update of frame k always comes just after reference[k + 1], and the drive of frame k + 1 is due
a whole period later). With the second kind the controller waits for the update before it
controls the next reference, otherwise it would never adapt W; with the first it must not wait,
the next drive frame would be late. :class:`UpdateWait` owns that decision:

* ``told`` (the launcher knows the source leads: ``reference_leads``) or learned: ``run``
  consecutive updates came after their next reference (a source that leads does so in every
  frame; on the bridge a late update is an isolated event of a busy host). One update that came
  before its next reference unlearns it (a source that leads cannot do that; a stall's burst of
  late updates on the bridge is then forgotten at the first update on time);
* never while the updates are missing: after ``run`` consecutive updates given up without
  arriving at all (the identifier is dead, restarting, or not identifying), the controller
  controls every reference as it comes; the first update that arrives again restores the wait.
  Waiting for a peer that is gone would control every other frame only (the wait ends at the
  second queued reference, and the older one's drive is past due by then).

Pure Python: the node reports what happened, the class answers.
"""

from __future__ import annotations


class UpdateWait:
    """The controller's wait for the update of the frame it controlled last (module docstring)."""

    def __init__(self, told: bool, run: int = 3) -> None:
        """:param told: the source is known to publish reference[k + 1] with error[k].
        :param run: consecutive frames of evidence to learn the wait or to call updates missing."""
        if run < 1:
            raise ValueError(f'run must be >= 1, got {run}')
        self.told, self.run = told, run
        self._trailing = 0  # consecutive updates that came after their next reference
        self.missing = 0  # consecutive updates given up that never came

    @property
    def trails(self) -> bool:
        """Whether the source publishes reference[k + 1] with error[k] (told or learned): the
        drive of a reference that has a newer one queued is past due."""
        return self.told or self._trailing >= self.run

    def should_wait(self) -> bool:
        """Whether to hold the next reference until the awaited update comes."""
        return self.trails and self.missing < self.run

    def arrived(self, after_next_reference: bool) -> None:
        """The awaited update came; ``after_next_reference``: a newer reference was queued."""
        self.missing = 0
        self._trailing = self._trailing + 1 if after_next_reference else 0

    def given_up(self) -> None:
        """The next reference was controlled without the awaited update."""
        self.missing += 1

    def came_late(self) -> None:
        """An update given up came after all (just after its next reference)."""
        self.missing = 0
        self._trailing += 1
