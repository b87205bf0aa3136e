"""`./avc test`: the whole test suite: ruff, then pytest over every package and test/.

Extra arguments go to pytest (e.g. `./avc test -k fxlms -x`).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    """Lint, then run the unit tests of every package and the graph tests."""
    root = Path(os.environ.get('AVC_ROOT', Path.cwd()))
    argv = list(argv or [])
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
