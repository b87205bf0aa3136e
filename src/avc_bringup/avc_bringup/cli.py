"""The `avc` command line: one entry point for the demo, simulations, the graph, bags and tests.

Each sub-command lives in its own module and exposes ``main(argv) -> int``; this module only
dispatches, so that importing the CLI stays cheap (no rclpy unless a graph sub-command runs).
"""

from __future__ import annotations

import importlib
import sys

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    'demo': ('avc_bringup.demo', 'set up and run the main job, print the result table'),
    'simulate': ('avc_bringup.simulate', 'run plant, controller, identifier and driver in-process'),
    'launch': ('avc_bringup.launcher', 'start a graph description as separate ROS 2 processes'),
    'run': ('avc_bringup.ros2run', "start one node's installed executable (as ros2 run does)"),
    'replay': ('avc_bringup.player', 'replay a recorded bag into the graph (or --verify a run)'),
    'report': ('avc_bringup.report', 'plots and a markdown summary of a recorded bag'),
    'bag': ('avc_bringup.bag_cli', 'bag tools: `./avc bag info BAG`'),
    'topic': ('avc_bringup.topic_cli', 'a running graph\'s topics: `./avc topic list|echo|hz`'),
    'test': ('avc_bringup.testing', 'run the whole test suite (ruff + pytest)'),
}


def usage() -> str:
    """Return the help text listing every sub-command."""
    width = max(len(name) for name in SUBCOMMANDS)
    rows = [f'  {name:<{width}}  {text}' for name, (_, text) in SUBCOMMANDS.items()]
    return 'usage: ./avc COMMAND [ARGS...]\n\ncommands:\n' + '\n'.join(rows) + '\n'


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``argv[0]`` to its sub-command module."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ('help', '-h', '--help'):
        print(usage(), end='')
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f'avc: unknown command {name!r}\n\n{usage()}', end='', file=sys.stderr)
        return 2
    module = importlib.import_module(SUBCOMMANDS[name][0])
    try:
        return int(module.main(rest) or 0)
    except KeyboardInterrupt:
        print('avc: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
