"""Bag tools: ``./avc bag info|record|recover``, bag reading helpers, the launcher's --record.

* ``./avc bag info BAG``: topics, types, counts, duration, the file's integrity (chunk CRCs,
  records; avc_bringup.bag_check), frames missing from the recording, the stored parameters;
* ``./avc bag record BAG [--topic T=TYPE ...] [--metadata-json F]``: record a running graph
  (streamed, :class:`avc_bringup.recorder.BagStream`) until Ctrl-C/SIGTERM;
* ``./avc bag recover BAG [--out NEW]``: rewrite the intact part of a bag whose recorder was
  killed or whose file is damaged;
* ``./avc bag make-example [OUT]``: record the example bag (bags/example/);
* ``./avc launch GRAPH --record [NAME]`` calls :func:`start_recording` /
  :meth:`RecordingProcess.stop` (``bags/NAME/``).

Reading helpers (:func:`open_bag`, :class:`BagData`) are shared by the player and the report.
A missing, corrupt or damaged bag is one line naming the problem (for a damaged one the time
range lost and the ``bag recover`` hint) and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from avc_bringup.bag_check import frame_gaps, scan_mcap
from avc_bringup.isolation import clean_after_kill, shm_files
from avc_bringup.recorder import BagError

SIGNAL_FRAME = 'avc_interfaces/msg/SignalFrame'

EXIT_BAD_BAG = 2
#: ``bag record`` ended without a single message.
EXIT_EMPTY = 3
#: Node parameters that count subscribers of lock-step outputs (raised by one for a recorder).
SUBSCRIBER_PARAMS = {
    'plant': {'reference_subscribers': 1, 'error_subscribers': 1, 'disturbance_subscribers': 0},
    'controller': {'control_subscribers': 2},
    'identifier': {'probe_subscribers': 1, 'error_w_subscribers': 1, 'estimate_subscribers': 1},
    'driver': {'drive_subscribers': 1},
}


# -- reading -----------------------------------------------------------------------------------
@dataclass
class BagData:
    """A bag read into memory: per topic the (log time [ns], serialized) messages."""

    path: Path
    topics: dict[str, str]
    messages: dict[str, list[tuple[int, bytes]]]
    metadata: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)
    _store: Any = None

    @property
    def store(self) -> Any:
        """The rosbags type store with the project's interfaces."""
        if self._store is None:
            from avc_bringup.recorder import typestore_for
            self._store = typestore_for(set(self.topics.values()))
        return self._store

    def topic(self, name: str) -> str | None:
        """The recorded name of ``name`` ('plant/error': '/plant/error' or '/ns/plant/error')."""
        if name in self.topics:
            return name
        want = '/' + name.lstrip('/')
        hits = [t for t in self.topics if t == want or t.endswith(want)]
        return hits[0] if len(hits) == 1 else (want if want in hits else None)

    def decoded(self, name: str) -> list[Any]:
        """The messages of a topic decoded with rosbags (empty if not recorded)."""
        t = self.topic(name)
        if t is None:
            return []
        return [self.store.deserialize_cdr(raw, self.topics[t]) for _, raw in self.messages[t]]

    def frames(self, name: str) -> dict[int, Any]:
        """SignalFrame data by first_sample: {first_sample: (N, C) array}."""
        import numpy as np
        out = {}
        for m in self.decoded(name):
            n = len(m.data) // max(int(m.channels), 1)
            out[int(m.first_sample)] = np.asarray(m.data, dtype=float).reshape(n, int(m.channels))
        return out

    def signal(self, name: str) -> Any:
        """The frames of a topic concatenated in first_sample order ((T, C); None if absent)."""
        import numpy as np
        frames = self.frames(name)
        if not frames:
            return None
        return np.concatenate([frames[k] for k in sorted(frames)])

    def frame_gaps(self) -> dict[str, list[tuple[int, int]]]:
        """Per SignalFrame topic with a break in its sequence of frames: [(first missing
        sample, frames missing)] (avc_bringup.bag_check.frame_gaps); a recording that lost
        frames, the bag itself intact."""
        out = {}
        for t, msgtype in self.topics.items():
            if msgtype != SIGNAL_FRAME or not self.messages[t]:
                continue
            frames = self.decoded(t)
            size = len(frames[0].data) // max(int(frames[0].channels), 1)
            gaps = frame_gaps([int(m.first_sample) for m in frames], size)
            if gaps:
                out[t] = gaps
        return out

    def frame_verdict(self) -> str:
        """One line: 'complete' or the frames missing per topic."""
        gaps = self.frame_gaps()
        if not gaps:
            return 'complete (every SignalFrame topic in sequence)'
        parts = []
        for t, g in sorted(gaps.items()):
            lost = sum(n for _, n in g)
            where = ', '.join(f'sample {k}' for k, _ in g[:3]) + (' ...' if len(g) > 3 else '')
            parts.append(f'{t} {lost} frame{"s" if lost != 1 else ""} ({len(g)} gap'
                         f'{"s" if len(g) != 1 else ""}: {where})')
        return 'frames missing: ' + '; '.join(parts)

    def estimates(self) -> dict[int, Any]:
        """spid/estimate taps (K, J, L) by valid_from."""
        import numpy as np
        out = {}
        for m in self.decoded('spid/estimate'):
            taps = np.asarray(m.data, dtype=float)
            out[int(m.valid_from)] = taps.reshape(int(m.sensors), int(m.actuators), int(m.taps))
        return out


def open_bag(path: str | Path, *, allow_partial: bool = False) -> BagData:
    """Read a bag (rosbag2 directory with metadata.yaml, or its .mcap file), after checking
    its MCAP file (avc_bringup.bag_check: chunk CRCs, record lengths, truncation).

    :param allow_partial: read the intact chunks of a damaged bag instead of refusing it
        (``BagData.info['integrity']`` says what was lost).
    :raises BagError: one line naming the problem (missing, killed recorder, damaged with the
        time range lost and the ``./avc bag recover`` hint).
    """
    p = Path(path)
    if p.is_file() and p.suffix == '.mcap':
        p = p.parent
    if not p.exists():
        raise BagError(f'bag {str(p)!r} does not exist')
    if not p.is_dir():
        raise BagError(f'{str(p)!r} is not a bag directory')
    if not (p / 'metadata.yaml').is_file():
        if list(p.glob('*.mcap')):
            raise BagError(f'bag {str(p)!r} has no metadata.yaml (was its recorder killed?); '
                           f'rewrite it with ./avc bag recover {p}')
        raise BagError(f'{str(p)!r} is not a bag (no metadata.yaml)')
    files = sorted(p.glob('*.mcap'))
    if not files:
        raise BagError(f'bag {str(p)!r} has no .mcap file')
    import yaml
    try:
        yml = yaml.safe_load((p / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        scan = scan_mcap(files[0])
    except (OSError, KeyError, TypeError, yaml.YAMLError) as err:
        raise BagError(f'bag {str(p)!r} cannot be read: {type(err).__name__}: {err}') from None
    topics, messages = scan.by_topic()
    times = [t for msgs in messages.values() for t, _ in msgs]
    verdict = scan.verdict(min(times, default=0))
    if not scan.ok and not allow_partial:
        raise BagError(f'bag {str(p)!r} is {verdict}; ./avc bag recover {p} rewrites its '
                       'intact part')
    meta_raw = yml.get('custom_data') or {}
    info = {'duration_ns': max(times) - min(times) if times else 0,
            'start_ns': min(times, default=0), 'end_ns': max(times, default=0),
            'message_count': len(times), 'storage': yml.get('storage_identifier'),
            'version': yml.get('version'), 'integrity': verdict, 'damaged': not scan.ok}
    metadata = {}
    for key, value in meta_raw.items():
        k = key.removeprefix('avc/')
        try:
            metadata[k] = json.loads(value)
        except ValueError:
            metadata[k] = value
    return BagData(path=p, topics=topics, messages=messages, metadata=metadata, info=info)


def bag_info_text(bag: BagData) -> str:
    """The ``./avc bag info`` text."""
    lines = [f'bag:        {bag.path}',
             f'storage:    {bag.info.get("storage")} (rosbag2 format {bag.info.get("version")})',
             f'duration:   {bag.info.get("duration_ns", 0) / 1e9:.4f} s (log time = sim time '
             f'of the header stamps)',
             f'messages:   {bag.info.get("message_count")}',
             f'integrity:  {bag.info.get("integrity")}',
             f'frames:     {bag.frame_verdict()}', 'topics:']
    width = max((len(t) for t in bag.topics), default=10)
    for t in sorted(bag.topics):
        lines.append(f'  {t:<{width}}  {len(bag.messages[t]):>7}  {bag.topics[t]}')
    lines.append('parameters:')
    for key in sorted(bag.metadata):
        value = bag.metadata[key]
        if key == 'node_parameters' and isinstance(value, dict):
            for node, params in value.items():
                lines.append(f'  {node}: ' + ', '.join(f'{k}={_short(v)}' for k, v in
                                                      sorted(params.items())))
        else:
            lines.append(f'  {key}: {_short(value, 400)}')
    return '\n'.join(lines)


def _short(value: Any, limit: int = 60) -> str:
    text = json.dumps(value, default=str) if not isinstance(value, str) else value
    return text if len(text) <= limit else text[:limit - 3] + '...'


# -- recording from the launcher ---------------------------------------------------------------
def _param_from_files(spec: Any, name: str) -> Any:
    """A parameter's value from the node's params files (last one wins), else None."""
    import yaml
    value = None
    for f in spec.params:
        try:
            data = yaml.safe_load(Path(f).read_text()) or {}
        except (OSError, yaml.YAMLError):
            continue
        for key, section in data.items():
            if key in ('/**', spec.name, f'/{spec.name}') and isinstance(section, dict):
                params = section.get('ros__parameters') or {}
                if name in params:
                    value = params[name]
    return value


#: Wall time [s] the plant waits, once matched, before its first frame when a recorder runs:
#: the recorder's readers must have matched the plant's writers too (a sample sent before is
#: only repaired at a heartbeat, by then overwritten in the writer's depth-10 history).
RECORD_START_DELAY_S = 1.0
#: ... and its wait for the recorder's acknowledgement of the last frames [s].
RECORD_ACK_TIMEOUT_S = 10.0


def add_recorder_subscribers(graph: Any, count: int = 1) -> None:
    """Raise every lock-step subscriber count of the graph's nodes by ``count`` (a recorder):
    the nodes then start only once it is matched, so it misses no frame; the plant's
    ``start_delay_s`` becomes at least :data:`RECORD_START_DELAY_S`."""
    for spec in graph.nodes:
        if spec.name == 'plant':
            current = spec.parameters.get('start_delay_s', _param_from_files(spec,
                                                                             'start_delay_s'))
            spec.parameters['start_delay_s'] = max(float(current or 0.3), RECORD_START_DELAY_S)
            # ... and at the end it waits for the recorder's acknowledgement of the last frames
            # (a lagging recorder's lost samples are repaired at a later heartbeat)
            spec.parameters['ack_timeout_s'] = RECORD_ACK_TIMEOUT_S
        for name, default in SUBSCRIBER_PARAMS.get(spec.name, {}).items():
            current = spec.parameters.get(name)
            if current is None:
                current = _param_from_files(spec, name)
            spec.parameters[name] = int(default if current is None else current) + count


def versions() -> dict[str, str]:
    """Versions of the interpreter and the main libraries."""
    from importlib import metadata as md
    out = {'python': sys.version.split()[0]}
    for pkg in ('rosbags', 'numpy', 'scipy', 'mcap'):
        with contextlib.suppress(md.PackageNotFoundError):
            out[pkg] = md.version(pkg)
    out['ros_distro'] = os.environ.get('ROS_DISTRO', 'jazzy')
    return out


def graph_metadata(graph: Any, run_fields: dict[str, Any] | None = None) -> dict[str, Any]:
    """The run parameters a launcher recording stores: graph, nodes, parameters, seed, versions."""
    nodes = {}
    for spec in graph.nodes:
        params = {}
        for f in spec.params:
            with contextlib.suppress(Exception):
                import yaml
                for key, section in (yaml.safe_load(Path(f).read_text()) or {}).items():
                    if key in ('/**', spec.name, f'/{spec.name}') and isinstance(section, dict):
                        params.update(section.get('ros__parameters') or {})
        params.update(spec.parameters)
        nodes[spec.name] = params
    meta: dict[str, Any] = {
        'graph': graph.name, 'graph_description': {
            'description': graph.description, 'namespace': graph.namespace,
            'nodes': [{'name': s.name, 'package': s.package, 'executable': s.executable,
                       'params': [str(p) for p in s.params], 'remap': s.remap,
                       'namespace': s.namespace} for s in graph.nodes]},
        'node_parameters': nodes, 'versions': versions(),
        'recorded_at': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}
    if run_fields is not None:
        meta['run'] = run_fields
        meta['seed'] = run_fields.get('seed', 0)
    elif 'plant' in nodes:
        meta['seed'] = nodes['plant'].get('seed', 0)
    return meta


def run_fields_for(graph_name: str, runs: Sequence[str], duration: float | None) -> dict | None:
    """The RunConfig (as a dict) a run_config graph is launched with (as the launcher's
    ``apply_run_config`` builds it, presets included), or None."""
    from avc_bringup import launcher
    g = launcher.load_graph(graph_name)
    if g.run_config is None:
        return None
    try:
        return launcher.run_config_of(g, runs, duration).to_dict()
    except launcher.GraphError:
        return None


def bags_root() -> Path:
    """Where named bags go: ``$AVC_ROOT/bags`` (else ./bags)."""
    return Path(os.environ.get('AVC_ROOT', '.')) / 'bags'


class RecordingProcess:
    """The recorder process of ``./avc launch --record`` (``./avc bag record``)."""

    def __init__(self, bag: Path, popen: subprocess.Popen, log_path: Path,
                 shm_before: set[str]) -> None:
        self.bag, self.popen, self.log_path = bag, popen, log_path
        self._shm_before = shm_before  # Fast DDS files before it started (cleaned after a kill)

    def wait_ready(self, timeout: float = 30.0) -> bool:
        """Wait until the recorder subscribed its topics (its log says so); False if it ended
        or the timeout passed."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.popen.poll() is None:
            try:
                if 'recording to' in self.log_path.read_text(errors='replace'):
                    return True
            except OSError:
                pass
            time.sleep(0.05)
        return False

    def stop(self, timeout: float = 15.0) -> int:
        """SIGINT (the recorder drains, then closes the bag), SIGKILL after ``timeout``."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
                clean_after_kill(self._shm_before)
        return int(self.popen.returncode)


def start_recording(graph: Any, name: str | None, domain_id: int, log_dir: Path,
                    run_fields: dict[str, Any] | None = None) -> RecordingProcess:
    """Start a recorder process for ``graph`` writing ``bags/NAME/``; raise the nodes'
    subscriber counts so that it misses no frame (call before start_graph).

    :raises FileExistsError: if the bag exists.
    """
    from avc_bringup.graph_run import TOPIC_TYPES
    name = name or f'{graph.name}-{time.strftime("%Y%m%d-%H%M%S")}'
    bag = Path(name) if os.sep in name else bags_root() / name
    if bag.exists():
        raise FileExistsError(f'bag {bag} exists already; choose another --record NAME')
    add_recorder_subscribers(graph)
    meta = graph_metadata(graph, run_fields)
    log_dir.mkdir(parents=True, exist_ok=True)
    meta_file = log_dir / 'recorder-metadata.json'
    meta_file.write_text(json.dumps(meta, default=str))
    cmd = [sys.executable, '-m', 'avc_bringup.bag_cli', 'record', str(bag),
           '--metadata-json', str(meta_file)]
    for topic, type_name in TOPIC_TYPES.items():
        cmd += ['--topic', f'{topic}={type_name}']
    if graph.namespace:
        cmd += ['--namespace', graph.namespace]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_LOG_DIR=str(log_dir / 'ros'),
               ROS_AUTOMATIC_DISCOVERY_RANGE=os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                            'LOCALHOST'), PYTHONUNBUFFERED='1')
    log_path = log_dir / 'recorder.log'
    before = shm_files()
    with open(log_path, 'w') as log:
        popen = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log,
                                 stderr=subprocess.STDOUT, env=env, start_new_session=True)
    return RecordingProcess(bag, popen, log_path, before)


# -- the recorder process ----------------------------------------------------------------------
def record(bag: Path, topics: dict[str, str], metadata: dict[str, Any], namespace: str = '',
           drain_s: float = 0.3, max_drain_s: float = 3.0, poll_s: float = 0.01,
           domain_id: int | None = None) -> int:
    """Record until SIGINT/SIGTERM, then drain (until ``drain_s`` without a message) and close.

    The recorder is polled every ``poll_s`` (its readers hold :data:`recorder.DEPTH` messages
    per topic: 1 s of frames at N = 10 and 10 kHz).

    :param domain_id: ROS_DOMAIN_ID to record on (None: the environment's).
    :return: 0; 2 if the bag cannot be created; EXIT_EMPTY if nothing was recorded.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from avc_bringup.recorder import BagStream, Recorder
    try:
        stream = BagStream(bag, metadata)
    except (FileExistsError, OSError) as err:
        print(f'avc bag record: error: {err}', file=sys.stderr)
        return EXIT_BAD_BAG
    stop: list[int] = []
    args = ['--ros-args', '-r', f'__ns:={namespace}'] if namespace else None
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO,
               **({} if domain_id is None else {'domain_id': int(domain_id)}))
    old = {s: signal.signal(s, lambda signum, _f: stop.append(signum))
           for s in (signal.SIGINT, signal.SIGTERM)}
    # polled, in no executor (Recorder.poll): no wake-up per message competes with the graph
    rec = Recorder(rclpy.get_default_context(), topics, discover=True, name='recorder',
                   stream=stream, keep=False)
    print(f'recording to {bag} ({len(topics)} topics + discovered ones)', file=sys.stderr,
          flush=True)
    try:
        while not stop:
            time.sleep(poll_s)
            rec.poll()
            stream.tick()
        # drain: what is in flight (the last frames of the graph) still goes into the bag
        quiet, t_end = time.monotonic(), time.monotonic() + max_drain_s
        while time.monotonic() < t_end and time.monotonic() - quiet < drain_s:
            time.sleep(poll_s)
            if rec.poll():
                quiet = time.monotonic()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        counts = dict(rec.counts)
        rec.stop_discovery()
        rec.node.destroy_node()
        rclpy.try_shutdown()
        stream.close({'recorded': counts})
    print(f'bag {bag}: ' + ', '.join(f'{t} {n}' for t, n in sorted(counts.items())),
          file=sys.stderr, flush=True)
    if not any(counts.values()):
        print(f'avc bag record: error: nothing was recorded into {bag} (no publisher of the '
              'topics on this ROS_DOMAIN_ID?)', file=sys.stderr, flush=True)
        return EXIT_EMPTY
    return 0


# -- the example bag ---------------------------------------------------------------------------
#: The RunConfig fields of bags/example/ (a short FIR-benchmark lock-step run).
EXAMPLE_RUN = {'frame': 100, 'duration_s': 1.0, 'seed': 0}


def make_example(out: str | Path, domain_id: int | None = None) -> Path:
    """Record the example bag: :data:`EXAMPLE_RUN` on the 4-process graph (run_graph), the bag
    moved to ``out`` (which must not exist)."""
    import shutil
    import tempfile

    from avc_bringup.graph_run import run_graph
    from avc_bringup.pipeline import RunConfig
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f'{out} exists and is not empty')
    with tempfile.TemporaryDirectory() as tmp:
        result = run_graph(RunConfig(**EXAMPLE_RUN), domain_id=domain_id, record_dir=tmp)
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.exists():
            out.rmdir()
        shutil.move(str(result.bag), out)
    return out


# -- command line ------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='avc bag', description='Bag tools.')
    sub = p.add_subparsers(dest='cmd', required=True)
    i = sub.add_parser('info', help='topics, types, counts, duration, stored parameters')
    i.add_argument('bag')
    i.add_argument('--json', action='store_true', help='print the stored parameters as JSON')
    r = sub.add_parser('record', help='record a running graph until Ctrl-C')
    r.add_argument('bag', help='bag directory (a bare name goes under bags/)')
    r.add_argument('--topic', action='append', default=[], metavar='TOPIC=TYPE',
                   help='subscribe at once (others are discovered), e.g. '
                   'plant/error=avc_interfaces/msg/SignalFrame')
    r.add_argument('--metadata-json', default=None, help='JSON file of run parameters to store')
    r.add_argument('--namespace', default=None,
                   help='namespace of the graph (default: the running graph\'s)')
    r.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID to record on (default: $ROS_DOMAIN_ID, else the one '
                   'running ./avc launch)')
    c = sub.add_parser('recover', help='rewrite the intact part of a bag (recorder killed, '
                       'file damaged)')
    c.add_argument('bag')
    c.add_argument('--out', default=None, help='new bag (default: BAG-recovered)')
    e = sub.add_parser('make-example', help='record the example bag (bags/example/)')
    e.add_argument('out', nargs='?', default=None, help='default: bags/example')
    return p


def main(argv: list[str] | None = None) -> int:
    """``./avc bag ...``."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        if args.cmd == 'info':
            bag = open_bag(args.bag)
            print(json.dumps(bag.metadata, indent=1, default=str) if args.json
                  else bag_info_text(bag))
            return 0
        if args.cmd == 'make-example':
            out = make_example(args.out or bags_root() / 'example')
            print(f'example bag: {out}')
            return 0
        if args.cmd == 'recover':
            from avc_bringup.recorder import recover_bag
            out, counts = recover_bag(args.bag, args.out)
            print(f'recovered {sum(counts.values())} messages into {out}: '
                  + ', '.join(f'{t} {n}' for t, n in sorted(counts.items())))
            return 0
        topics = {}
        for item in args.topic:
            t, sep, ty = item.partition('=')
            if not sep:
                print(f'avc bag record: error: --topic {item!r}: expected TOPIC=TYPE',
                      file=sys.stderr)
                return 2
            topics[t] = ty
        meta = {}
        if args.metadata_json:
            meta = json.loads(Path(args.metadata_json).read_text())
        bag_path = Path(args.bag) if os.sep in args.bag else bags_root() / args.bag
        from avc_bringup import running
        attached = running.attach('avc bag record', args.domain_id, args.namespace)
        if attached is None:
            return 2
        domain, namespace = attached
        return record(bag_path, topics, meta, namespace, domain_id=domain)
    except BagError as err:
        print(f'avc bag: error: {err}', file=sys.stderr)
        return EXIT_BAD_BAG
    except (OSError, ValueError, RuntimeError) as err:
        print(f'avc bag: error: {err}', file=sys.stderr)
        return EXIT_BAD_BAG


if __name__ == '__main__':
    sys.exit(main())
