"""UpdateWait: the free-running controller's wait for an update, on simulated sources.

Each frame k the update of k comes before reference[k + 1] ('early', the hardware bridge), after
it ('late', a source that publishes reference[k + 1] with error[k]) or never ('lost', a dead
identifier). :func:`run` plays the controller node's calls (controller_node._control_free) and
counts what a user would see: frames waited for, references dropped because a wait ended only at
the second queued reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from anc_controller.update_wait import UpdateWait


def run(wait: UpdateWait, kinds: list[str]) -> dict[str, int]:
    waited = dropped = 0
    for kind in kinds:
        if wait.should_wait():
            waited += 1
            if kind == 'early':
                wait.arrived(after_next_reference=False)
            elif kind == 'late':
                wait.arrived(after_next_reference=True)
            else:  # given up at the second reference; the first one's drive is past due
                wait.given_up()
                dropped += 1
        elif kind == 'early':
            wait.arrived(after_next_reference=False)
        else:
            wait.given_up()
            if kind == 'late':
                wait.came_late()
    return {'waited': waited, 'dropped': dropped}


def test_a_source_told_to_lead_is_waited_for_from_the_first_frame() -> None:
    w = UpdateWait(told=True)
    assert w.should_wait() and w.trails
    assert run(w, ['late'] * 20) == {'waited': 20, 'dropped': 0}


def test_a_leading_source_is_learned_in_run_frames() -> None:
    w = UpdateWait(told=False, run=3)
    assert not w.should_wait()
    assert run(w, ['late'] * 20)['waited'] == 17


@pytest.mark.parametrize('seed', range(20))
def test_isolated_late_updates_of_a_busy_host_do_not_make_the_bridge_wait(seed: int) -> None:
    """The bridge: 10 % of the updates late at random (one in a row of three: 0.1 %), 2000
    frames. One late update set the wait for the rest of the run before (every other frame
    controlled once the identifier died)."""
    rng = np.random.default_rng(seed)
    kinds = ['late' if x < 0.1 else 'early' for x in rng.random(2000)]
    w = UpdateWait(told=False)
    r = run(w, kinds)
    assert r['waited'] <= 0.01 * len(kinds), r
    assert r['dropped'] == 0


@pytest.mark.parametrize('told', [True, False])
def test_a_dead_identifier_is_not_waited_for(told: bool) -> None:
    """A leading source; the identifier dead for 100 frames, then back."""
    w = UpdateWait(told=told, run=3)
    run(w, ['late'] * 10)
    assert w.should_wait()
    r = run(w, ['lost'] * 100)
    assert r['dropped'] == 3, r  # then every reference is controlled as it comes
    assert not w.should_wait() and w.trails
    run(w, ['late'])  # the first update back restores the wait
    assert w.should_wait()


def test_a_stall_burst_is_unlearned() -> None:
    w = UpdateWait(told=False, run=3)
    run(w, ['late'] * 4)  # a stall: several updates in a row after their next reference
    assert w.trails
    run(w, ['early'])
    assert not w.trails and not w.should_wait()


def test_run_must_be_positive() -> None:
    with pytest.raises(ValueError, match='run must be >= 1'):
        UpdateWait(told=False, run=0)
