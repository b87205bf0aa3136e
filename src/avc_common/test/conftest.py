"""Isolation of the avc_common unit tests that create rclpy nodes (no graph of processes).

Set before rclpy starts a participant: a domain id from the pid (0-101), localhost-only
discovery and a private ROS_LOG_DIR.
"""

from __future__ import annotations

import os
import tempfile

os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 102))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='avc-common-test-ros-log-'))
