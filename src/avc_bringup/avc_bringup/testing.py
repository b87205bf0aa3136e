"""`./avc test`: the whole test suite: ruff, then pytest over every package and test/.

Extra arguments go to pytest (e.g. `./avc test -k fxlms -x`).

`./avc test --stress N [--hog] [pytest args]`: the multi-process tests only (the ``multiprocess``
marker, test/conftest.py MULTIPROCESS_FILES) N times in a row, optionally with a CPU hog (one
busy process, a core's worth of load) running throughout, then a table of each test's passes
out of N. Exit 0 only when every test passed in every run. What a change to a node, the
launcher or a multi-process test is checked with before it lands (issue 17): a flaky verdict
shows as a count below N.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    """Lint, then run the unit tests of every package and the graph tests (or --stress)."""
    root = Path(os.environ.get('AVC_ROOT', Path.cwd()))
    argv = list(argv or [])
    if '--stress' in argv:
        try:
            runs, hog, rest = parse_stress(argv)
        except ValueError as err:
            print(f'avc test: {err}', file=sys.stderr)
            return 2
        return stress(root, runs, hog, rest)
    lint = subprocess.run([sys.executable, '-m', 'ruff', 'check', 'src', 'test', 'bench'],
                          cwd=root)
    if lint.returncode != 0:
        print('avc test: ruff found problems (see above)', file=sys.stderr)
        return lint.returncode
    paths = sorted(str(p.relative_to(root)) for p in (root / 'src').glob('*/test'))
    paths.append('test')
    rc = subprocess.run([sys.executable, '-m', 'pytest', *paths, *argv], cwd=root).returncode
    if rc == 5:
        print('avc test: pytest collected no tests', file=sys.stderr)
    return rc


def parse_stress(argv: list[str]) -> tuple[int, bool, list[str]]:
    """(runs, hog, the other arguments) of ``--stress N [--hog] ...``."""
    i = argv.index('--stress')
    if i + 1 >= len(argv) or not argv[i + 1].isdigit() or int(argv[i + 1]) < 1:
        raise ValueError('--stress needs a number of runs >= 1, e.g. --stress 5')
    runs = int(argv[i + 1])
    rest = argv[:i] + argv[i + 2:]
    hog = '--hog' in rest
    return runs, hog, [a for a in rest if a != '--hog']


def outcomes(junit_xml: Path) -> dict[str, str]:
    """{test id: 'passed' | 'failed' | 'skipped'} of one pytest --junitxml report."""
    out: dict[str, str] = {}
    for case in ET.parse(junit_xml).getroot().iter('testcase'):
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        tags = {child.tag for child in case}
        out[name] = ('failed' if tags & {'failure', 'error'} else
                     'skipped' if 'skipped' in tags else 'passed')
    return out


def tally(reports: list[dict[str, str]]) -> dict[str, Counter[str]]:
    """Per test, how many runs it passed, failed or was skipped in (a run that did not
    report a test counts as a failure of it: the run ended early)."""
    names = sorted({name for rep in reports for name in rep})
    return {name: Counter(rep.get(name, 'failed') for rep in reports) for name in names}


def stress(root: Path, runs: int, hog: bool, extra: list[str]) -> int:
    """Run the multi-process tests ``runs`` times (module docstring)."""
    busy = (subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            if hog else None)
    reports: list[dict[str, str]] = []
    try:
        with tempfile.TemporaryDirectory(prefix='avc-stress-') as tmp:
            for k in range(runs):
                xml = Path(tmp) / f'run{k}.xml'
                print(f'avc test --stress: run {k + 1} of {runs}'
                      + (' (with a CPU hog)' if hog else ''), flush=True)
                subprocess.run([sys.executable, '-m', 'pytest', 'test', '-m', 'multiprocess',
                                f'--junitxml={xml}', *extra], cwd=root)
                reports.append(outcomes(xml) if xml.exists() else {})
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    table = tally(reports)
    if not table:
        print('avc test --stress: no multi-process test ran', file=sys.stderr)
        return 5
    width = max(len(name) for name in table)
    print(f"\n{'test':<{width}}  passed  failed  skipped   (of {runs} runs"
          + (', CPU hog on' if hog else '') + ')')
    for name, count in table.items():
        mark = '' if count['failed'] == 0 else '   <- flaky' if count['passed'] else '   <- fails'
        print(f"{name:<{width}}  {count['passed']:6d}  {count['failed']:6d}  "
              f"{count['skipped']:7d}{mark}")
    bad = sum(1 for count in table.values() if count['failed'])
    print(f'{len(table)} tests, {bad} failed in at least one run')
    return 0 if bad == 0 else 1
