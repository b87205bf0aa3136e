"""Where a running launch can be found by other ``./avc`` commands (pure Python, no rclpy).

Why: each launch draws its own ROS_DOMAIN_ID (from its pid, so that two launches do not see
each other), and a second terminal did not know it: ``./avc bag record live1 --topic ...``
recorded nothing from a running graph and exited 0. A launch now writes one JSON file per run
under ``log/running/`` (:func:`register`: pid, graph, ROS_DOMAIN_ID, namespace, log folder,
start time) and removes it when it ends (:func:`unregister`); :func:`find` lists the entries
whose launcher is still alive (a launcher killed with SIGKILL leaves a file whose pid is gone:
it is skipped and removed) and :func:`choose` picks the one a command attaches to.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path


@dataclass(frozen=True)
class RunningGraph:
    """One running launch, as :func:`register` recorded it."""

    pid: int
    graph: str
    domain_id: int
    log_dir: str
    namespace: str = ''
    started: float = 0.0

    def describe(self) -> str:
        """One line: graph, domain, pid, since when, logs."""
        since = time.strftime('%H:%M:%S', time.localtime(self.started))
        return (f'{self.graph} (ROS_DOMAIN_ID={self.domain_id}, launcher pid {self.pid}, '
                f'since {since}, logs {self.log_dir})')


def registry(root: str | Path) -> Path:
    """The directory of the entries (``<root>/log/running``)."""
    return Path(root) / 'log' / 'running'


def register(root: str | Path, entry: RunningGraph) -> Path:
    """Write ``entry`` (``<pid>.json``, replaced atomically); return its path."""
    d = registry(root)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f'{entry.pid}.json'
    tmp = path.with_suffix('.tmp')
    tmp.write_text(json.dumps(asdict(entry)))
    tmp.replace(path)
    return path


def unregister(root: str | Path, pid: int | None = None) -> None:
    """Remove the entry of ``pid`` (default: this process), if there."""
    with contextlib.suppress(FileNotFoundError):
        (registry(root) / f'{os.getpid() if pid is None else pid}.json').unlink()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def find(root: str | Path) -> list[RunningGraph]:
    """The running launches, oldest first; entries of launchers that are gone are removed."""
    out = []
    d = registry(root)
    for path in sorted(d.glob('*.json')) if d.is_dir() else []:
        try:
            entry = RunningGraph(**json.loads(path.read_text()))
        except (OSError, ValueError, TypeError):
            continue  # being written, or not ours
        if _alive(entry.pid):
            out.append(entry)
        else:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
    return sorted(out, key=lambda e: e.started)


def choose(root: str | Path, graph: str | None = None) -> RunningGraph:
    """The running launch to attach to: the only one (or the only one of ``graph``).

    :raises LookupError: none running, or several (the message lists them and how to choose).
    """
    running = [e for e in find(root) if graph is None or e.graph == graph]
    if len(running) == 1:
        return running[0]
    what = f'graph {graph!r}' if graph else 'graph'
    if not running:
        raise LookupError(f'no running {what} found (start one with ./avc launch GRAPH, or give '
                          '--domain-id)')
    raise LookupError(f'{len(running)} running {what}s: '
                      + '; '.join(e.describe() for e in running)
                      + ' (choose one with --domain-id)')


def resolve(root: str | Path, domain_id: int | None, namespace: str | None,
            environ: dict[str, str] | None = None) -> tuple[int | None, str, RunningGraph | None]:
    """(ROS_DOMAIN_ID, namespace, the launch attached to) for a command of a second terminal:
    ``domain_id`` if given, else $ROS_DOMAIN_ID (None: leave it to the environment), else the
    running launch's (:func:`choose`), whose namespace is used unless one is given.

    :raises LookupError: no domain given or set and not exactly one launch running; a domain
        outside 0..101.
    """
    env = os.environ if environ is None else environ
    if domain_id is not None:
        if not 0 <= domain_id <= 101:
            raise LookupError(f'--domain-id {domain_id}: must be in 0..101')
        return domain_id, namespace or '', None
    if env.get('ROS_DOMAIN_ID', '').isdigit():
        return None, namespace or '', None
    found = choose(root)
    return found.domain_id, found.namespace if namespace is None else namespace, found


def attach(prog: str, domain_id: int | None,
           namespace: str | None) -> tuple[int | None, str] | None:
    """:func:`resolve` for a command of a second terminal (``prog``: its name in messages),
    under ``$AVC_ROOT``: (domain, namespace), saying on stderr which launch it attaches to;
    None after a one-line error on stderr."""
    import sys
    try:
        domain, ns, found = resolve(os.environ.get('AVC_ROOT', '.'), domain_id, namespace)
    except LookupError as err:
        print(f'{prog}: error: {err}', file=sys.stderr)
        return None
    if found is not None:
        print(f'{prog}: attaching to {found.describe()}', file=sys.stderr)
    return domain, ns


__all__ = ['RunningGraph', 'attach', 'choose', 'find', 'register', 'registry', 'resolve',
           'unregister']
