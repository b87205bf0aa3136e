"""Isolation of graph runs on a shared machine (tests, fault benchmarks): a ROS domain id of
their own, and the Fast DDS shared-memory files a killed participant leaves behind.

Used by test/conftest.py and avc_bringup.faults (bench/robustness.py --multi-process).
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import os
import signal
import subprocess
import sys
from pathlib import Path

LOCK_DIR = Path('/tmp/avc-domain-locks')
SHM = Path('/dev/shm')
_counter = itertools.count()


# -- domain ids --------------------------------------------------------------------------------
def claim_domain_id() -> tuple[int, int]:
    """Claim a free domain id (lock file); return (domain id, lock fd)."""
    LOCK_DIR.mkdir(exist_ok=True)
    start = (os.getpid() * 7 + next(_counter)) % 102
    for i in range(102):
        domain = (start + i) % 102
        fd = os.open(LOCK_DIR / f'{domain}.lock', os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return domain, fd
        except OSError:
            os.close(fd)
    raise RuntimeError('no free ROS domain id in 0..101')


# -- leftovers ---------------------------------------------------------------------------------
def child_pids(root: int | None = None) -> list[int]:
    """All live descendants of ``root`` (default: this process), from /proc."""
    root = os.getpid() if root is None else root
    parents: dict[int, list[int]] = {}
    for status in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = status.read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if fields[0] == 'Z':
            continue
        parents.setdefault(int(fields[1]), []).append(int(status.parent.name))
    out, todo = [], [root]
    while todo:
        for pid in parents.get(todo.pop(), []):
            out.append(pid)
            todo.append(pid)
    return out


def shm_files() -> set[str]:
    """Names of the Fast DDS shared-memory files in /dev/shm."""
    return {p.name for p in SHM.glob('*fastrtps*')} if SHM.is_dir() else set()


def shm_in_use() -> set[str]:
    """Fast DDS files mapped or opened by any live process."""
    used = set()
    for proc in Path('/proc').glob('[0-9]*'):
        try:
            used.update(line.rsplit('/', 1)[-1].strip() for line in
                        (proc / 'maps').read_text().splitlines() if '/dev/shm/' in line)
            for fd in (proc / 'fd').iterdir():
                target = os.readlink(fd)
                if target.startswith('/dev/shm/'):
                    used.add(target.rsplit('/', 1)[-1])
        except OSError:
            continue
    return used


def stale_shm(before: set[str]) -> set[str]:
    """Fast DDS files created since ``before`` that no live process uses."""
    new = shm_files() - before
    if not new:
        return set()
    used = shm_in_use()

    def base(name: str) -> str:
        return name.removeprefix('sem.').removesuffix('_mutex').removesuffix('_el')

    used_bases = {base(n) for n in used}
    return {n for n in new if base(n) not in used_bases}


def fastdds_shm_clean() -> None:
    """Run ``fastdds shm clean`` from the venv (removes unused segments and ports)."""
    tool = Path(sys.prefix) / 'bin' / 'fastdds'
    if tool.exists():
        subprocess.run([str(tool), 'shm', 'clean'], capture_output=True, timeout=30, check=False)


def kill_tree(pids: list[int]) -> None:
    """SIGKILL the given processes (children of this test)."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def clean_after_kill(before: set[str]) -> list[str]:
    """After participants were SIGKILLed: ``fastdds shm clean`` (the segments), then remove the
    shared-memory port files (``fastrtps_port*``, which the tool leaves) created since
    ``before`` that no live process uses; return the names removed."""
    fastdds_shm_clean()
    gone = []
    for name in sorted(stale_shm(before)):
        if 'fastrtps_port' in name:
            with contextlib.suppress(OSError):
                (SHM / name).unlink()
                gone.append(name)
    return gone
