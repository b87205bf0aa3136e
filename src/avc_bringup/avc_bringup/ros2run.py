"""`./avc run PKG EXE [ARGS...]`: start one node's installed executable, as `ros2 run` does.

The executable is resolved through the ament index (``get_package_prefix(PKG)/lib/PKG/EXE``),
so this is the same file that ``ros2 run PKG EXE`` starts on a full ROS 2 install.
"""

from __future__ import annotations

import os
import sys

from avc_bringup.launcher import GraphError, resolve_executable


def main(argv: list[str] | None = None) -> int:
    """Replace this process by the node's executable with the remaining arguments."""
    argv = list(argv or [])
    if len(argv) < 2 or argv[0] in ('-h', '--help'):
        print('usage: ./avc run PACKAGE EXECUTABLE [--ros-args ...]', file=sys.stderr)
        return 2
    try:
        exe = resolve_executable(argv[0], argv[1])
    except GraphError as err:
        print(f'avc run: {err}', file=sys.stderr)
        return 2
    os.execv(str(exe), [str(exe), *argv[2:]])
    return 0  # not reached
