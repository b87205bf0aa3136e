"""Cost of recording a lock-step run: ``./avc python bench/record_overhead.py [--graph G]``.

A run of 10 s of signal on the 4-process graph (``--graph fir-benchmark``: N = 100, 1000
frames; ``--graph gearbox``: the demo's gearbox graph, N = 300, its 2 s of pre-identification
and 9.5 s of control rounded up to whole frames, 384 frames), alternately without and with the
streaming recorder (``./avc launch GRAPH --record``'s code path), ``--reps`` times each. Per
run: the plant's steady real-time factor (after frame 0, from its log) and, with recording,
the recorded count of every topic against what the lock-step contract says was published (F
frames per frame topic, F + 1 probes, estimates and clocks; F from the plant's log). Prints a
table and writes bench/out/record_overhead[_gearbox].json. Pass: 0 drops and the median RTF
with recording within 10 % of the median without."""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

from avc_bringup import bag_cli
from avc_bringup.graph_run import _parse_plant_log
from avc_bringup.launcher import apply_overrides, default_domain_id, load_graph, start_graph
from avc_bringup.recorder import bag_counts

FRAME_TOPICS = ('/plant/reference', '/plant/error', '/plant/disturbance', '/anc/control',
                '/spid/error_w', '/actuator/drive')
PLUS_ONE = ('/spid/probe', '/spid/estimate', '/clock')
#: Control time per graph: 10 s of signal (the gearbox: + its 2 s of pre-identification; the
#: launcher rounds the run up to whole frames of 300 samples).
DEFAULT_DURATION = {'fir-benchmark': 10.0, 'gearbox': 9.5}


def one_run(record: bool, duration: float, domain: int, work: Path, tag: str,
            graph_name: str = 'fir-benchmark') -> dict:
    """One graph run; returns its RTF, wall time and (recording) counts and drops."""
    graph = load_graph(graph_name)
    apply_overrides(graph, duration=duration)
    log_dir = work / f'{tag}-logs'
    rec = None
    if record:
        fields = bag_cli.run_fields_for(graph_name, [], duration)
        rec = bag_cli.start_recording(graph, str(work / tag), domain, log_dir, fields)
        if not rec.wait_ready():
            raise RuntimeError(f'recorder did not start: {rec.log_path}')
    t0 = time.monotonic()
    handle = start_graph(graph, domain, log_dir)
    try:
        status = handle.wait(60 + 20 * duration)
    finally:
        handle.stop()
        if rec is not None:
            rec.stop()
    wall = time.monotonic() - t0
    text = handle.processes['plant'].log_path.read_text(errors='replace')
    m = re.search(r'run complete: (\d+) frames of (\d+) samples', text)
    frames, frame_size = (int(m.group(1)), int(m.group(2))) if m else (0, 0)
    graph_wall, rtf, rt = _parse_plant_log(text)
    out = {'record': record, 'status': status, 'frames': frames, 'frame_size': frame_size,
           'rtf': rtf,
           'graph_wall_s': graph_wall, 'wall_s': wall, 'round_trip_ms': rt}
    if rec is not None:
        counts = bag_counts(rec.bag)
        expected = {t: frames for t in FRAME_TOPICS} | {t: frames + 1 for t in PLUS_ONE}
        out['recorded'] = {t: counts.get(t, 0) for t in expected}
        out['published'] = expected
        out['drops'] = {t: expected[t] - counts.get(t, 0) for t in expected}
        out['bag_bytes'] = sum(f.stat().st_size for f in rec.bag.glob('*'))
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the table, write the JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--reps', type=int, default=3)
    p.add_argument('--graph', default='fir-benchmark', choices=tuple(DEFAULT_DURATION))
    p.add_argument('--duration', type=float, default=None,
                   help='signal of control [s] (default: 10 s of signal in all)')
    args = p.parse_args(argv)
    if args.duration is None:
        args.duration = DEFAULT_DURATION[args.graph]
    domain = default_domain_id()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.reps):
            for record in (False, True):
                r = one_run(record, args.duration, domain, Path(tmp), f'r{rep}-{int(record)}',
                            args.graph)
                runs.append(r)
                print(f'rep {rep} {"record " if record else "plain  "} status {r["status"]} '
                      f'frames {r["frames"]} RTF {r["rtf"]} drops '
                      f'{sum(r.get("drops", {}).values()) if record else "-"}', flush=True)
    plain = [r['rtf'] for r in runs if not r['record'] and r['rtf']]
    rec = [r['rtf'] for r in runs if r['record'] and r['rtf']]
    med_plain, med_rec = statistics.median(plain), statistics.median(rec)
    drops = sum(sum(r['drops'].values()) for r in runs if r['record'])
    ratio = med_rec / med_plain
    ok = drops == 0 and all(r['status'] == 0 for r in runs) and ratio >= 0.9
    print(f'\n{"":<14}{"median RTF":>11}{"runs":>28}')
    print(f'{"no recording":<14}{med_plain:>11.2f}   {", ".join(f"{x:.2f}" for x in plain)}')
    print(f'{"recording":<14}{med_rec:>11.2f}   {", ".join(f"{x:.2f}" for x in rec)}')
    print(f'RTF ratio recording / none: {ratio:.3f} (pass >= 0.90); dropped messages: {drops}')
    last = [r for r in runs if r['record']][-1]
    print(f'{"topic":<20}{"published":>10}{"recorded":>10}')
    for t in last['published']:
        print(f'{t:<20}{last["published"][t]:>10}{last["recorded"][t]:>10}')
    print('PASS' if ok else 'FAIL')
    suffix = '' if args.graph == 'fir-benchmark' else f'_{args.graph}'
    out = Path(__file__).resolve().parent / 'out' / f'record_overhead{suffix}.json'
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({'graph': args.graph, 'duration_s': args.duration,
                               'frame': last['frame_size'], 'reps': args.reps,
                               'median_rtf_plain': med_plain, 'median_rtf_record': med_rec,
                               'rtf_ratio': ratio, 'drops': drops, 'pass': ok, 'runs': runs},
                              indent=1, default=str))
    print(f'wrote {out}')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
