"""Replay a recorded bag: ``./avc replay BAG [options]``.

Three uses (DESIGN.md §6):

* **publish** (default): the bag's topics (``--topics``, ``--remap a:=b``) are published as
  the raw recorded CDR bytes by rclpy publishers of the recorded types, with ``/clock`` from the
  bag; ``--rate K`` paces them at K x the recorded (sim) time, ``--lockstep`` publishes the
  messages of one log time (one frame) at a time and waits until the graph answered on
  ``--ack-topic`` (default ``anc/control``) before the next frame. ``--record OUT`` records what
  the graph under test publishes (e.g. a controller with other parameters fed by a run's
  sensor topics: the open-loop replay) into a new bag.
* ``--drive-plant``: the recorded reference and disturbance drive the in-process pipeline
  (:func:`avc_bringup.pipeline.run` with ``reference=``/``disturbance=`` injected into the FIR
  plant, its secondary path as the model) with ``--method`` / ``--set run.FIELD=V``; prints the
  result table.
* ``--verify``: replays the plant topics of a lock-step run into the controller and identifier
  cores (in-process, in the recorded order, with the parameters stored in the bag: the cores the
  nodes run) and checks that their outputs equal the recorded ``anc/control``,
  ``spid/error_w``, ``spid/probe`` and ``spid/estimate`` bit for bit; ``--set
  controller.mu_w=0.02`` (or ``identifier.X``, ``run.X``) changes a parameter first. Exit 0:
  identical; 1: a diff summary (first differing frame, topic, max abs difference).

A missing or corrupt bag: one line, exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avc_bringup.bag_cli import BagData, open_bag
from avc_bringup.recorder import BagError
from avc_bringup.run_summary import outcome

EXIT_MISMATCH = 1
EXIT_USAGE = 2
#: Topics whose recorded values --verify recomputes.
VERIFIED = ('anc/control', 'spid/error_w', 'spid/probe', 'spid/estimate')


# -- parameters ------------------------------------------------------------------------------
def _tuples(value: Any) -> Any:
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def run_config_from_bag(bag: BagData, sets: Sequence[str] = ()) -> Any:
    """The RunConfig stored in the bag, with ``NODE.FIELD=VALUE`` changes applied.

    ``controller.X`` / ``identifier.X`` change a ControllerConfig / IdentifierConfig field (as
    ``controller_options`` / ``identifier_options``), ``run.X`` (or a bare ``X``) a RunConfig
    field; the value is parsed as YAML.

    :raises BagError: if the bag stores no run (not recorded from a RunConfig).
    :raises ValueError: for an unknown field.
    """
    import yaml

    from anc_controller.fxlms import ControllerConfig
    from avc_bringup.pipeline import RunConfig
    from secondary_path_id.identifier import IdentifierConfig
    stored = bag.metadata.get('run')
    if not isinstance(stored, dict):
        raise BagError(f'bag {str(bag.path)!r} stores no run parameters (avc/run): it was not '
                       'recorded from a RunConfig (run_graph or ./avc launch fir-benchmark '
                       '--record)')
    fields = {k: _tuples(v) if k in ('harmonics', 'speed_steps') else v
              for k, v in stored.items()}
    fields['controller_options'] = dict(fields.get('controller_options') or {})
    fields['identifier_options'] = dict(fields.get('identifier_options') or {})
    known = {f.name for f in dataclasses.fields(RunConfig)}
    for item in sets:
        key, sep, raw = item.partition('=')
        if not sep:
            raise ValueError(f'--set {item!r}: expected NODE.FIELD=VALUE, e.g. '
                             'controller.mu_w=0.02')
        value = yaml.safe_load(raw) if raw.strip() else ''
        node, dot, name = key.strip().partition('.')
        if not dot:
            node, name = 'run', node
        if node == 'controller':
            names = {f.name for f in dataclasses.fields(ControllerConfig)}
            if name not in names:
                raise ValueError(f'--set {item!r}: ControllerConfig has no field {name!r}')
            fields['controller_options'][name] = value
        elif node == 'identifier':
            names = {f.name for f in dataclasses.fields(IdentifierConfig)}
            if name not in names:
                raise ValueError(f'--set {item!r}: IdentifierConfig has no field {name!r}')
            fields['identifier_options'][name] = value
        elif node == 'run':
            if name not in known:
                raise ValueError(f'--set {item!r}: RunConfig has no field {name!r}')
            fields[name] = _tuples(value)
        else:
            raise ValueError(f'--set {item!r}: NODE must be controller, identifier or run')
    return RunConfig(**{k: v for k, v in fields.items() if k in known})


# -- verify ------------------------------------------------------------------------------------
@dataclass
class TopicDiff:
    """How one re-computed topic compares with the recording."""

    topic: str
    frames: int = 0
    differing: int = 0
    first_frame: int | None = None
    first_sample: int | None = None
    max_abs_diff: float = 0.0
    missing: int = 0

    @property
    def identical(self) -> bool:
        """Every frame equal bit for bit and none missing."""
        return self.differing == 0 and self.missing == 0 and self.frames > 0


@dataclass
class VerifyReport:
    """The result of :func:`verify`."""

    bag: Path
    frames: int
    frame_size: int
    sets: list[str]
    topics: dict[str, TopicDiff] = field(default_factory=dict)
    wall_s: float = 0.0

    @property
    def identical(self) -> bool:
        """Every verified topic identical."""
        return all(d.identical for d in self.topics.values())

    def first(self) -> TopicDiff | None:
        """The topic with the earliest differing frame."""
        bad = [d for d in self.topics.values() if d.first_frame is not None]
        return min(bad, key=lambda d: (d.first_frame, VERIFIED.index(d.topic))) if bad else None

    def text(self) -> str:
        """A table and a one-line verdict."""
        rows = [f'verify {self.bag}: {self.frames} frames of {self.frame_size} samples'
                + (f', with {" ".join(self.sets)}' if self.sets else '')
                + f' ({self.wall_s:.2f} s)',
                f'  {"topic":<14} {"frames":>6} {"differ":>6} {"missing":>7} {"first":>6} '
                f'{"max |diff|":>11}']
        for d in self.topics.values():
            rows.append(f'  {d.topic:<14} {d.frames:>6} {d.differing:>6} {d.missing:>7} '
                        f'{"-" if d.first_frame is None else d.first_frame:>6} '
                        f'{d.max_abs_diff:>11.3e}')
        first = self.first()
        if self.identical:
            rows.append('IDENTICAL: the cores reproduce every recorded output bit for bit')
        elif first is not None:
            rows.append(f'DIFFERENT: first at frame {first.first_frame} (first_sample '
                        f'{first.first_sample}) on {first.topic}; max |diff| '
                        + ', '.join(f'{d.topic} {d.max_abs_diff:.3e}'
                                    for d in self.topics.values() if d.differing))
        else:
            rows.append('FRAMES MISSING: the bag is intact but its recording lacks '
                        + ', '.join(f'{d.missing} {d.topic}' for d in self.topics.values()
                                    if d.missing) + ' frames: nothing to compare them with')
        return '\n'.join(rows)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {'bag': str(self.bag), 'frames': self.frames, 'identical': self.identical,
                'sets': self.sets, 'topics': {t: dataclasses.asdict(d)
                                              for t, d in self.topics.items()}}


def _compare(diff: TopicDiff, index: int, k0: int, recorded: np.ndarray | None,
             computed: np.ndarray) -> None:
    diff.frames += 1
    if recorded is None:
        diff.missing += 1
        return
    computed = np.asarray(computed, dtype=float)
    if recorded.shape != computed.shape or not np.array_equal(recorded, computed):
        diff.differing += 1
        if diff.first_frame is None:
            diff.first_frame, diff.first_sample = index, k0
        if recorded.shape == computed.shape:
            with np.errstate(invalid='ignore'):
                d = float(np.nanmax(np.abs(recorded - computed)))
            diff.max_abs_diff = max(diff.max_abs_diff, d)
        else:
            diff.max_abs_diff = float('inf')


def verify(bag: BagData, sets: Sequence[str] = ()) -> VerifyReport:
    """Re-run the controller and identifier cores on the recorded plant topics.

    Per frame k, in the nodes' order (DESIGN.md §4): probe[k] and the estimate in force, control
    on reference[k], identifier update on error[k] (with probe[k] and q[k]), controller update;
    each output is compared with the recorded one.
    """
    from avc_bringup.pipeline import build_cores
    t0 = time.perf_counter()
    run = run_config_from_bag(bag, sets)
    cores = build_cores(run)
    ctl, ident = cores.controller, cores.identifier
    n = run.frame
    refs, errs = bag.frames('plant/reference'), bag.frames('plant/error')
    if not refs or not errs:
        raise BagError(f'bag {str(bag.path)!r} has no plant/reference or plant/error frames')
    rec = {'anc/control': bag.frames('anc/control'), 'spid/error_w': bag.frames('spid/error_w'),
           'spid/probe': bag.frames('spid/probe')}
    est = bag.estimates()
    report = VerifyReport(bag=bag.path, frames=0, frame_size=n, sets=list(sets),
                          topics={t: TopicDiff(t) for t in VERIFIED})
    use_estimate = run.method != 'fxlms-true-s'
    j = ctl.num_actuators if hasattr(ctl, 'num_actuators') else cores.plant.num_actuators
    k = cores.plant.num_errors
    starts = sorted(k0 for k0 in refs if k0 in errs)
    for index, k0 in enumerate(starts):
        if index and k0 != starts[index - 1] + n:
            break  # a gap in the recording: stop at it
        v = ident.probe(n)
        _compare(report.topics['spid/probe'], index, k0, rec['spid/probe'].get(k0), v)
        _compare(report.topics['spid/estimate'], index, k0, est.get(k0), ident.s_hat)
        out = ctl.control(refs[k0], ident.s_hat if use_estimate else None)
        _compare(report.topics['anc/control'], index, k0, rec['anc/control'].get(k0),
                 np.hstack((out.y, out.q)))
        idout = ident.update(errs[k0], v, np.array(out.q))
        e_ws = np.hstack((idout.e_w, idout.e_s, errs[k0]))  # as the identifier node sends it
        _compare(report.topics['spid/error_w'], index, k0, rec['spid/error_w'].get(k0), e_ws)
        ctl.update(errs[k0], np.array(e_ws[:, :k]), np.array(e_ws[:, k:2 * k]))
        report.frames += 1
    end = starts[0] + report.frames * n
    # after the last frame: the probe and the estimate for the next one
    _compare(report.topics['spid/probe'], report.frames, end, rec['spid/probe'].get(end),
             ident.probe(n))
    _compare(report.topics['spid/estimate'], report.frames, end, est.get(end), ident.s_hat)
    del j
    report.wall_s = time.perf_counter() - t0
    return report


# -- bag-driven plant --------------------------------------------------------------------------
def drive_plant(bag: BagData, method: str | None = None, sets: Sequence[str] = ()) -> Any:
    """Run the in-process pipeline with the bag's reference and disturbance injected.

    The plant adds a secondary-path model S * u to the recorded disturbance: the recorded (rig)
    signals plus S close the loop in simulation. S is the FIR benchmark's for its bags and the
    gearbox's linearised path for gearbox bags (pipeline.make_run_plant; speed steps and ramps
    are in the recorded reference, so the run's own are dropped, and S is the first speed's).

    :return: the pipeline's RunResult.
    """
    from avc_bringup.pipeline import run
    x, d = bag.signal('plant/reference'), bag.signal('plant/disturbance')
    if x is None or d is None:
        raise BagError(f'bag {str(bag.path)!r} needs plant/reference and plant/disturbance for '
                       '--drive-plant')
    extra = [f'run.method={method}'] if method else []
    config = run_config_from_bag(bag, [*sets, *extra])
    total = min(len(x), len(d))
    control = total - config.preid_samples
    if control <= 0:
        raise BagError(f'bag {str(bag.path)!r}: {total} samples do not cover the '
                       f'{config.preid_samples} of pre-identification')
    config = dataclasses.replace(config, duration_s=control / config.fs)
    if config.plant == 'gearbox':
        config = dataclasses.replace(config, speed_steps=(), speed_ramps=(), change_at_s=None)
    return run(config, reference=x[:total], disturbance=d[:total])


def summary_outcome(s: dict[str, Any]) -> tuple[int, str]:
    """run_summary.outcome of a pipeline summary (RunResult.summary())."""
    att = s.get('attenuation_db')
    return outcome(bool(s.get('diverged')), None if att is None else [att])


def result_table(s: dict[str, Any], title: str) -> str:
    """A pipeline summary (RunResult.summary()) as a small table, its verdict last."""
    rows = [title]
    for key in ('attenuation_db', 'time_to_20db_s', 'delta_s_db', 'diverged', 'final_w_norm',
                'samples', 'wall_time_s'):
        value = s.get(key)
        text = f'{value:.4g}' if isinstance(value, float) else str(value)
        rows.append(f'  {key:<16} {text}')
    status, reason = summary_outcome(s)
    rows.append(f'verdict: {reason}' + (f' (exit {status})' if status else ''))
    return '\n'.join(rows)


# -- publishing --------------------------------------------------------------------------------
def _qos_for(type_name: str) -> Any:
    from avc_common.qos import ESTIMATE, MONITOR, RECORDER
    if type_name.endswith('/SecondaryPath'):
        return ESTIMATE
    if type_name.endswith('/SignalFrame'):
        return RECORDER
    return MONITOR


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    """``a:=b`` strings -> {'/a': '/b'} (names made absolute)."""
    out = {}
    for item in items:
        src, sep, dst = item.partition(':=')
        if not (sep and src and dst):
            raise ValueError(f'--remap {item!r}: expected FROM:=TO')
        out['/' + src.lstrip('/')] = '/' + dst.lstrip('/')
    return out


@dataclass
class PlayStats:
    """What :func:`play` published."""

    published: dict[str, int]
    groups: int
    wall_s: float
    recorded: dict[str, int] | None = None
    bag: Path | None = None


def play(bag: BagData, topics: Sequence[str] | None = None, remap: dict[str, str] | None = None,
         rate: float | None = None, lockstep: bool = False, ack_topic: str = 'anc/control',
         step_topic: str = 'plant/reference', wait_subscribers: int = 1,
         record: str | Path | None = None, record_topics: Sequence[str] = (),
         timeout: float = 30.0, clock: bool = True, start_delay: float = 0.5,
         before_ack: Sequence[str] = ('plant/reference', 'spid/estimate')) -> PlayStats:
    """Publish the bag's messages (raw CDR bytes) in log-time order.

    :param topics: topics to publish (default: every recorded one but /clock, /rosout,
        /diagnostics and monitor/*); /clock is published from the bag if ``clock``.
    :param remap: recorded name -> published name.
    :param rate: pace at ``rate`` x the recorded time (None and not lockstep: as fast as
        possible).
    :param lockstep: messages of one log time (one frame) at a time: first those of
        ``before_ack``, then, if ``step_topic`` was among them, wait for the graph's answer (the
        next message on ``ack_topic``), then the others of that log time.
    :param wait_subscribers: subscribers every publisher waits for before the first message.
    :param record: also record the graph's answers (``record_topics``, else the discovered
        ones) into this new bag.
    :param timeout: wall time [s] for each wait.
    :param start_delay: wall time [s] between the subscribers being matched and the first
        message (the graph under test finishes its own matching: as the plant's start_delay_s).
    :raises TimeoutError: when the graph does not answer.
    """
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rosgraph_msgs.msg import Clock

    from avc_bringup.recorder import BagStream, Recorder, get_message
    remap = remap or {}
    skip = ('/rosout', '/diagnostics', '/clock', '/parameter_events')
    chosen = [bag.topic(t) for t in topics] if topics else [
        t for t in bag.topics if t not in skip and '/monitor/' not in t
        and not t.startswith('/monitor')]
    if None in chosen:
        missing = [t for t, c in zip(topics or [], chosen, strict=False) if c is None]
        raise BagError(f'bag {str(bag.path)!r} has no topic(s) {missing}; it has '
                       f'{sorted(bag.topics)}')
    own = not rclpy.ok()
    if own:
        rclpy.init()
    executor = EventsExecutor()
    node = rclpy.create_node('player', start_parameter_services=False)
    executor.add_node(node)
    pubs = {t: node.create_publisher(get_message(bag.topics[t]), remap.get(t, t),
                                     _qos_for(bag.topics[t])) for t in chosen}
    clock_topic = bag.topic('/clock')
    clock_pub = node.create_publisher(Clock, '/clock', 10) if clock else None
    ack_name = '/' + ack_topic.lstrip('/')
    ack_count = [0]
    ack_sub = None
    if lockstep:
        from avc_interfaces.msg import SignalFrame
        ack_sub = node.create_subscription(SignalFrame, ack_name,
                                           lambda _m: ack_count.__setitem__(0, ack_count[0] + 1),
                                           _qos_for('x/SignalFrame'))
    rec = stream = None
    if record is not None:
        stream = BagStream(record, {'replayed_from': str(bag.path), 'source': bag.metadata})
        rec_topics = {('/' + t.lstrip('/')): 'avc_interfaces/msg/SignalFrame'
                      for t in record_topics}
        rec = Recorder(rclpy.get_default_context(), rec_topics, discover=not rec_topics,
                       name='player_recorder', stream=stream, keep=False)
        executor.add_node(rec.node)

    def spin_until(done: Any, what: str) -> None:
        t0 = time.monotonic()
        while not done():
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f'replay: timed out after {timeout} s waiting for {what}')
            executor.spin_once(timeout_sec=0.01)

    published = dict.fromkeys(chosen, 0)
    t_start = time.monotonic()
    groups = steps = 0
    try:
        spin_until(lambda: all(p.get_subscription_count() >= wait_subscribers
                               for p in pubs.values()) and (
                       ack_sub is None or ack_sub.get_publisher_count() >= 1),
                   f'{wait_subscribers} subscriber(s) on {sorted(pubs)}')
        t_delay = time.monotonic() + start_delay
        while time.monotonic() < t_delay:
            executor.spin_once(timeout_sec=0.02)
        t_start = time.monotonic()
        merged = sorted((t_ns, i, topic, raw) for topic in chosen
                        for i, (t_ns, raw) in enumerate(bag.messages[topic]))
        clocks = sorted(bag.messages.get(clock_topic, [])) if clock_topic else []
        ci = 0
        step_name = bag.topic(step_topic) if lockstep else None
        before = {bag.topic(t) for t in before_ack} - {None}
        i = 0
        t0_log = merged[0][0] if merged else 0
        while i < len(merged):
            t_ns = merged[i][0]
            if rate:
                due = t_start + (t_ns - t0_log) / 1e9 / rate
                while time.monotonic() < due:
                    executor.spin_once(timeout_sec=max(0.0, min(0.01, due - time.monotonic())))
            if clock_pub is not None:
                while ci < len(clocks) and clocks[ci][0] <= t_ns:
                    clock_pub.publish(clocks[ci][1])
                    ci += 1
                if not clocks:
                    clock_pub.publish(Clock(clock=_time_msg(t_ns)))
            group = []
            while i < len(merged) and merged[i][0] == t_ns:
                group.append(merged[i])
                i += 1
            # causal order of one frame (DESIGN.md §4): what the graph answers on the ack
            # topic (reference, the estimate in force), the answer, then the rest (error, ...)
            first = [g for g in group if g[2] in before]
            rest = [g for g in group if g[2] not in before]
            for _, _, topic, raw in first:
                pubs[topic].publish(raw)
                published[topic] += 1
            groups += 1
            if lockstep and any(g[2] == step_name for g in first):
                steps += 1
                spin_until(lambda s=steps: ack_count[0] >= s, f'{ack_name} frame {steps}')
            for _, _, topic, raw in rest:
                pubs[topic].publish(raw)
                published[topic] += 1
            executor.spin_once(timeout_sec=0)
        if clock_pub is not None:  # the clock after the last message (the run's end)
            for _, raw in clocks[ci:]:
                clock_pub.publish(raw)
        for p in pubs.values():
            p.wait_for_all_acked()
        if rec is not None:  # the last answers
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.05)
    finally:
        recorded = None
        if rec is not None and stream is not None:
            recorded = dict(rec.counts)
            executor.remove_node(rec.node)
            rec.destroy()
            stream.close({'recorded': recorded})
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        if own:
            rclpy.try_shutdown()
    return PlayStats(published=published, groups=groups, wall_s=time.monotonic() - t_start,
                     recorded=recorded, bag=Path(record) if record is not None else None)


def _time_msg(t_ns: int) -> Any:
    from builtin_interfaces.msg import Time
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


# -- command line ------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='avc replay', description='Replay a recorded bag.')
    p.add_argument('bag')
    p.add_argument('--topics', nargs='+', default=None, help='topics to publish')
    p.add_argument('--remap', action='append', default=[], metavar='FROM:=TO')
    pace = p.add_mutually_exclusive_group()
    pace.add_argument('--rate', type=float, default=None, help='pace at K x recorded time')
    pace.add_argument('--lockstep', action='store_true',
                      help='one frame at a time, each after the graph answered on --ack-topic')
    p.add_argument('--ack-topic', default='anc/control')
    p.add_argument('--step-topic', default='plant/reference')
    p.add_argument('--wait-subscribers', type=int, default=1)
    p.add_argument('--record', default=None, metavar='OUT', help='record the answers to a bag')
    p.add_argument('--record-topics', nargs='+', default=(), help='topics to record (default: '
                   'discovered)')
    p.add_argument('--timeout', type=float, default=30.0)
    p.add_argument('--verify', action='store_true',
                   help='re-run the controller and identifier cores and compare bit for bit')
    p.add_argument('--drive-plant', action='store_true',
                   help='the recorded reference and disturbance drive the in-process pipeline')
    p.add_argument('--method', default=None, help='--drive-plant: the method to run')
    p.add_argument('--set', dest='sets', action='append', default=[],
                   metavar='NODE.FIELD=VALUE', help='controller.X, identifier.X or run.X')
    p.add_argument('--json', action='store_true', help='--verify: print JSON')
    p.add_argument('--allow-partial', action='store_true',
                   help='use the intact part of a damaged bag (default: refuse it)')
    return p


def main(argv: list[str] | None = None) -> int:
    """``./avc replay``."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        bag = open_bag(args.bag, allow_partial=args.allow_partial)
        if bag.info.get('damaged'):
            print(f'avc replay: warning: --allow-partial: using the intact part of '
                  f'{bag.path}: {bag.info["integrity"]}', file=sys.stderr)
        if args.verify:
            report = verify(bag, args.sets)
            print(json.dumps(report.as_dict(), indent=1) if args.json else report.text())
            return 0 if report.identical else EXIT_MISMATCH
        if args.drive_plant:
            result = drive_plant(bag, args.method, args.sets)
            summary = result.summary()
            print(result_table(summary, f'bag-driven plant ({bag.path}): method '
                               f'{result.config.method}, {len(result.e)} samples of control'))
            return summary_outcome(summary)[0]
        stats = play(bag, args.topics, parse_remaps(args.remap), args.rate, args.lockstep,
                     args.ack_topic, args.step_topic, args.wait_subscribers, args.record,
                     args.record_topics, args.timeout)
        print(f'replayed {sum(stats.published.values())} messages in {stats.groups} steps '
              f'({stats.wall_s:.2f} s): ' + ', '.join(f'{t} {n}' for t, n in
                                                      sorted(stats.published.items())))
        if stats.bag is not None:
            print(f'recorded {stats.bag}: {stats.recorded}')
        return 0
    except BagError as err:
        print(f'avc replay: error: {err}', file=sys.stderr)
        return EXIT_USAGE
    except (ValueError, TimeoutError, FileExistsError) as err:
        print(f'avc replay: error: {err}', file=sys.stderr)
        return EXIT_USAGE


if __name__ == '__main__':
    sys.exit(main())
