"""Isolation of graph runs on a shared machine (tests, fault benchmarks): a ROS domain id of
their own, and the Fast DDS shared-memory files a killed participant leaves behind.

Used by test/conftest.py, the launcher and the recorder (after a SIGKILL at their stop) and
avc_bringup.faults (bench/robustness.py --multi-process).
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import os
import shutil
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


#: Fast DDS 2.14 (the Jazzy wheels): a port file is a boost.interprocess segment whose PortNode
#: starts at this offset: the reference count (uint32) at +8, the port id (uint32) at +20.
#: Read from the files of live ports here (references 1-3, the port id of the file's name).
_PORT_NODE = 256


def port_references(path: Path) -> int | None:
    """The reference count of a Fast DDS shared-memory port file (``fastrtps_port<id>``):
    how many Port objects of live or dead processes hold it. None if the file does not have the
    expected layout (its port id is not the one of its name) or cannot be read."""
    try:
        port_id = int(path.name.removeprefix('fastrtps_port'))
        with open(path, 'rb') as f:
            f.seek(_PORT_NODE)
            head = f.read(24)
    except (OSError, ValueError):
        return None
    if len(head) < 24 or int.from_bytes(head[20:24], 'little') != port_id:
        return None
    return int.from_bytes(head[8:12], 'little')


def orphan_ports(names: set[str]) -> set[str]:
    """Of ``names``, the port files that nobody holds (reference count 0).

    Fast DDS leaves one now and then when participants end cleanly at the same time: the last
    Port to close takes the port's named mutex before it removes the file, and when another
    process removed that mutex just before (closing the same port), the removal is skipped
    (seen here: ``fastrtps_port<id>`` with count 0 and no ``_el`` lock or ``sem.*_mutex``, left
    by a run whose four nodes all exited 0). Not a crash: a killed process never releases its
    references, so its ports keep a count > 0. Fast DDS opens such a file again when the port id
    is next used; ``fastdds shm clean`` does not remove it."""
    return {n for n in names if n.startswith('fastrtps_port') and '_' not in n[13:]
            and port_references(SHM / n) == 0}


def remove_shm(names: set[str]) -> list[str]:
    """Remove the given /dev/shm files; return the names removed."""
    gone = []
    for name in sorted(names):
        with contextlib.suppress(OSError):
            (SHM / name).unlink()
            gone.append(name)
    return gone


def fastdds_shm_clean() -> None:
    """Run ``fastdds shm clean`` (on PATH, else the venv's; removes unused segments)."""
    tool = shutil.which('fastdds') or str(Path(sys.prefix) / 'bin' / 'fastdds')
    if Path(tool).exists():
        subprocess.run([tool, 'shm', 'clean'], capture_output=True, timeout=30, check=False)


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
    return remove_shm({n for n in stale_shm(before) if 'fastrtps_port' in n})
