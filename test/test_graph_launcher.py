"""The launcher: executables resolved as ros2 run does, runs to completion, Ctrl-C, failures."""

from __future__ import annotations

import ast
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from avc_bringup.launcher import (
    GraphError,
    apply_overrides,
    load_graph,
    node_command,
    resolve_executable,
    start_graph,
)

SRC = Path(__file__).resolve().parents[1] / 'src'
PEERLESS = ['plant.reference_subscribers=0', 'plant.error_subscribers=0',
            'plant.drive_publishers=0']


def console_scripts(setup_py: Path) -> list[tuple[str, str]]:
    """(executable, 'module:function') pairs declared in a setup.py."""
    out = []
    for node in ast.walk(ast.parse(setup_py.read_text())):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    for item in ast.literal_eval(value):
                        exe, target = (s.strip() for s in item.split('='))
                        out.append((exe, target))
    return out


def test_every_node_executable_resolves_as_ros2_run() -> None:
    from ament_index_python.packages import get_package_prefix, get_packages_with_prefixes
    index = get_packages_with_prefixes()
    packages = sorted(p.parent.name for p in SRC.glob('*/package.xml'))
    assert packages, SRC
    missing = [p for p in packages if p not in index]
    assert not missing, f'packages not in the ament index: {missing}'
    checked = []
    for pkg in packages:
        setup_py = SRC / pkg / 'setup.py'
        if not setup_py.exists():
            continue
        for exe, _target in console_scripts(setup_py):
            path = Path(get_package_prefix(pkg)) / 'lib' / pkg / exe
            assert path.is_file() and os.access(path, os.X_OK), path
            assert resolve_executable(pkg, exe) == path
            checked.append(f'{pkg}/{exe}')
    assert 'gear_plant_sim/plant_node' in checked


def test_every_entry_point_module_exists() -> None:
    import importlib.util
    missing = [f'{pkg}: {target}' for pkg in sorted(p.parent.name for p in SRC.glob('*/setup.py'))
               for _, target in console_scripts(SRC / pkg / 'setup.py')
               if importlib.util.find_spec(target.partition(':')[0]) is None]
    assert not missing, f'entry points without a module: {missing}'


def test_node_command_matches_ros2_run_conventions() -> None:
    graph = load_graph('plant-only')
    from avc_bringup.launcher import apply_overrides
    apply_overrides(graph, ['plant.frame_size=50', 'plant.plant_options={change_at: 5}'],
                    duration=2)
    graph.namespace = '/rig1'
    cmd = node_command(graph.node('plant'), graph.namespace)
    assert cmd[0] == str(resolve_executable('gear_plant_sim', 'plant_node'))
    assert cmd[1] == '--ros-args' and cmd[2] == '--params-file'
    assert cmd[3].endswith('config/params/common.yaml')
    assert cmd[5].endswith('config/params/plant.yaml')
    assert cmd[6:8] == ['-p', 'frame_size:=50']
    assert "plant_options:='{change_at: 5}'" in cmd
    assert 'duration_s:=2.0' in cmd
    assert cmd[-4:] == ['-r', '__ns:=/rig1', '-r', '__node:=plant']


def test_the_hardware_bridge_waits_for_the_drivers_reference_reader_too() -> None:
    # issue 17: the driver's watchdog subscribes plant/reference; counted as the controller's,
    # the bridge started once it had matched, and a controller matched later lost reference[0]
    sim, rig = load_graph('fir-benchmark-rig'), load_graph('fir-benchmark-rig')
    apply_overrides(sim, duration=1.0)
    apply_overrides(rig, duration=1.0, plant='hardware', backend='loopback')
    want = sim.node('plant').parameters['reference_subscribers'] + 1
    assert rig.node('plant').parameters['reference_subscribers'] == want
    assert rig.node('driver').parameters['watchdog_timeout_s'] > 0


def test_bad_descriptions_are_clear_errors(tmp_path) -> None:
    with pytest.raises(GraphError, match=r'available: .*plant-only'):
        load_graph('no-such-graph')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('nodes:\n  - {name: a, package: gear_plant_sim, executable: plant_node, x: 1}\n')
    with pytest.raises(GraphError, match=r"unknown \['x'\]"):
        load_graph(bad)
    bad.write_text('nodes:\n  - {name: a, package: no_such_pkg, executable: x}\n')
    with pytest.raises(GraphError, match="package 'no_such_pkg' is not in the ament index"):
        start_graph(bad, domain_id=0, log_dir=tmp_path / 'logs')
    with pytest.raises(GraphError, match=r'NODE\.PARAM=VALUE'):
        start_graph('plant-only', domain_id=0, log_dir=tmp_path / 'logs', sets=['frame_size=5'])


def test_free_running_plant_graph_completes_and_counts_misses(ros, ros_env, tmp_path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64
    node = ros.node('watch')
    diags, misses = [], []
    node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
    node.create_subscription(Float64, 'monitor/missed_frames', misses.append, 10)
    handle = start_graph('plant-only', domain_id=int(ros_env['ROS_DOMAIN_ID']),
                         log_dir=tmp_path / 'logs', duration=4.0,
                         sets=['plant.mode=free', 'plant.frame_size=100', *PEERLESS])
    try:
        # 4 s of wall time: /diagnostics comes once per second, and discovery of the watching
        # node can take a second or more on a loaded machine.
        ros.spin_until(lambda: handle.poll() is not None, 40, 'the free-running plant')
    finally:
        handle.stop()
    assert handle.result == 0, (tmp_path / 'logs' / 'plant.log').read_text()
    log = (tmp_path / 'logs' / 'plant.log').read_text()
    assert 'run complete: 400 frames' in log and '400 missed' in log
    assert misses and misses[-1].data > 0, (len(diags), node.get_topic_names_and_types())
    values = {kv.key: kv.value for a in diags for s in a.status for kv in s.values}
    assert int(values['missed_frames']) > 0
    assert (tmp_path / 'logs' / 'ros').is_dir()


def launch_cli(tmp_path: Path, domain: str, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, '-m', 'avc_bringup.cli', 'launch', *args, '--domain-id', domain,
           '--log-dir', str(tmp_path / 'logs')]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def test_launch_cli_sigint_stops_every_node(ros_env, tmp_path) -> None:
    p = launch_cli(tmp_path, ros_env['ROS_DOMAIN_ID'], 'plant-only',
                   '--set', 'plant.match_timeout_s=60')
    log = tmp_path / 'logs' / 'plant.log'
    deadline = time.monotonic() + 20
    while not ((log.exists() and 'waiting' in log.read_text()) or 'plant, lockstep' in
               (log.read_text() if log.exists() else '')):
        assert time.monotonic() < deadline and p.poll() is None, 'plant did not start'
        time.sleep(0.05)
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=20)
    assert p.returncode == 130, out
    assert 'plant: exit 0' in out and 'killed' not in out
    print(f'launcher stop after SIGINT: {time.monotonic() - t0:.2f} s')


def test_launch_cli_reports_a_failing_node(ros_env, tmp_path) -> None:
    p = launch_cli(tmp_path, ros_env['ROS_DOMAIN_ID'], 'plant-only',
                   '--set', 'plant.match_timeout_s=0.5')
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 1, out
    assert "node 'plant' failed with status 1" in out and 'peers not matched' in out


def test_launch_cli_completes_with_status_0(ros_env, tmp_path) -> None:
    p = launch_cli(tmp_path, ros_env['ROS_DOMAIN_ID'], 'plant-only', '--duration', '0.2',
                   *[a for s in ['plant.mode=free', *PEERLESS] for a in ('--set', s)])
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 0, out
    assert 'run complete' in out


def test_stop_escalates_to_sigkill_for_a_stuck_node(monkeypatch, tmp_path) -> None:
    from avc_bringup import launcher
    monkeypatch.setattr(launcher, 'STOP_WAITS', (0.3, 0.3, 5.0))
    stuck = ('import signal, sys, time\n'
             'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
             'signal.signal(signal.SIGTERM, signal.SIG_IGN)\n'
             'print("ready", flush=True)\n'
             'time.sleep(60)\n')
    log = tmp_path / 'stuck.log'
    with open(log, 'w') as out:
        popen = subprocess.Popen([sys.executable, '-c', stuck], stdout=out,
                                 stderr=subprocess.STDOUT, start_new_session=True)
    spec = launcher.NodeSpec(name='stuck', package='x', executable='x')
    graph = launcher.Graph(name='g', nodes=[spec])
    handle = launcher.GraphHandle(graph, [launcher.NodeProcess(spec, [], log, popen)], tmp_path, 0)
    deadline = time.monotonic() + 10
    while 'ready' not in log.read_text():
        assert time.monotonic() < deadline
        time.sleep(0.02)
    t0 = time.monotonic()
    assert handle.stop() == launcher.EXIT_INTERRUPTED
    assert popen.returncode == -signal.SIGKILL and handle.killed == ['stuck']
    assert time.monotonic() - t0 < 3.0


def test_cpus_are_checked_and_mapped_onto_the_usable_cpus(tmp_path, monkeypatch) -> None:
    from avc_bringup import launcher
    bad = tmp_path / 'bad.yaml'
    bad.write_text('nodes:\n  - {name: a, package: gear_plant_sim, executable: plant_node, '
                   'cpus: [-1]}\n')
    with pytest.raises(GraphError, match=r'cpus must be a list of CPU indices >= 0, got \[-1\]'):
        load_graph(bad)
    spec = launcher.NodeSpec(name='a', package='x', executable='x', cpus=[0, 3])
    monkeypatch.setattr(os, 'sched_getaffinity', lambda _pid: {4, 6})
    assert launcher.node_cpus(spec) == {4, 6}  # indices 0 and 3 of (4, 6), modulo 2
    monkeypatch.setattr(os, 'sched_getaffinity', lambda _pid: {5})
    assert launcher.node_cpus(spec) is None  # one CPU: never pinned
    assert launcher.node_cpus(launcher.NodeSpec(name='b', package='x', executable='x')) is None
    # the shipped lock-step graphs alternate their critical path between two cores
    for name in ('fir-benchmark', 'gearbox'):
        cpus = {n.name: n.cpus for n in load_graph(name).nodes}
        assert cpus == {'plant': [0], 'identifier': [1], 'controller': [0], 'driver': [1]}


def test_a_node_runs_pinned_to_its_cpus(ros_env, tmp_path) -> None:
    from avc_bringup import launcher
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip('one CPU: the launcher does not pin')
    graph = load_graph('plant-only')
    graph.node('plant').cpus = [1]
    want = launcher.node_cpus(graph.node('plant'))
    handle = start_graph(graph, domain_id=int(ros_env['ROS_DOMAIN_ID']),
                         log_dir=tmp_path / 'logs', sets=['plant.match_timeout_s=60'])
    try:
        pid = handle.processes['plant'].popen.pid
        log = tmp_path / 'logs' / 'plant.log'
        deadline = time.monotonic() + 20
        while 'plant, lockstep' not in (log.read_text() if log.exists() else ''):
            assert time.monotonic() < deadline and handle.poll() is None, 'plant did not start'
            time.sleep(0.05)
        # every thread (the DDS ones were created after the pin) runs on the wanted CPU only
        threads = list(Path(f'/proc/{pid}/task').iterdir())
        assert len(threads) > 1
        assert all(os.sched_getaffinity(int(t.name)) == want for t in threads)
    finally:
        handle.stop()
    unpinned = start_graph(graph, domain_id=int(ros_env['ROS_DOMAIN_ID']),
                           log_dir=tmp_path / 'logs2', sets=['plant.match_timeout_s=60'],
                           pin=False)
    try:
        assert os.sched_getaffinity(unpinned.processes['plant'].popen.pid) == \
            os.sched_getaffinity(0)
    finally:
        unpinned.stop()


def test_a_second_terminal_records_the_running_graph(ros_env, tmp_path) -> None:
    """`./avc bag record` in another shell (no ROS_DOMAIN_ID set) finds the running launch
    through log/running/ and records it; the entry goes when the launch ends; with no launch
    running it says so (exit 2) instead of recording nothing with exit 0.

    Bounds: the plant starts publishing within the launch's start-up (< 20 s on a busy 2-core
    machine, as above); the recorder discovers it within Fast DDS discovery (< 10 s here, 2 s
    typically), then records for 2 s of free-running frames (100 frames per second)."""
    from avc_bringup import running
    from avc_bringup.bag_cli import open_bag
    root = tmp_path / 'root'
    env = dict(os.environ, AVC_ROOT=str(root))
    other = {k: v for k, v in env.items() if k != 'ROS_DOMAIN_ID'}  # the second terminal
    lonely = subprocess.run([sys.executable, '-m', 'avc_bringup.cli', 'bag', 'record',
                             str(tmp_path / 'none')], env=other, capture_output=True, text=True,
                            timeout=60)
    assert lonely.returncode == 2 and 'no running graph' in lonely.stderr, lonely.stderr
    sets = [a for s in ['plant.mode=free', *PEERLESS] for a in ('--set', s)]
    launch = subprocess.Popen([sys.executable, '-m', 'avc_bringup.cli', 'launch', 'plant-only',
                               '--duration', '0', *sets, '--domain-id', ros_env['ROS_DOMAIN_ID']],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True, start_new_session=True)
    rec = None
    try:
        deadline = time.monotonic() + 20.0
        while not running.find(root):
            assert time.monotonic() < deadline and launch.poll() is None, 'no launch registered'
            time.sleep(0.05)
        entry = running.find(root)[0]
        assert entry.domain_id == int(ros_env['ROS_DOMAIN_ID']) and entry.graph == 'plant-only'
        assert Path(entry.log_dir).name.endswith(f'-{launch.pid}')  # one folder per launch
        rec = subprocess.Popen([sys.executable, '-m', 'avc_bringup.cli', 'bag', 'record',
                                str(tmp_path / 'live1'), '--topic',
                                'plant/error=avc_interfaces/msg/SignalFrame'],
                               env=other, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
        def topic(*a: str) -> subprocess.CompletedProcess:
            return subprocess.run([sys.executable, '-m', 'avc_bringup.cli', 'topic',
                                   '--wait', '10', *a], env=other, capture_output=True,
                                  text=True, timeout=60)

        listed = topic('list')
        assert listed.returncode == 0 and '/plant/error' in listed.stdout, listed
        assert 'avc_interfaces/msg/SignalFrame' in listed.stdout
        echoed = topic('echo', 'plant/error', '--count', '3')
        assert echoed.returncode == 0 and echoed.stdout.count('first_sample') == 3, echoed
        hz = topic('hz', 'plant/error', '--window', '2')
        assert hz.returncode == 0 and ' Hz over ' in hz.stdout, hz
        rate = float(hz.stdout.split(': ')[1].split(' Hz')[0])
        assert 20.0 < rate < 200.0, hz.stdout  # the plant's free-running frames, N / fs
        missing = topic('--wait', '1', 'echo', 'no/such_topic')
        assert missing.returncode == 3 and 'no publisher' in missing.stderr, missing
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=30)
        assert rec.returncode == 0, err
        assert 'attaching to plant-only' in err
        bag = open_bag(tmp_path / 'live1')
        assert len(bag.messages[bag.topic('plant/error')]) > 100, bag.info
    finally:
        if rec is not None and rec.poll() is None:
            rec.kill()
        launch.send_signal(signal.SIGINT)
        out, _ = launch.communicate(timeout=30)
    assert launch.returncode == 0, out
    assert running.find(root) == []


def test_a_launch_whose_loop_runs_away_at_the_drive_limit_exits_4(ros_env, tmp_path) -> None:
    """The paper's Eriksson baseline on the FIR graph: W grows while the drive sits at its
    limit and e stays bounded (it exited 0 with 'diverged False'); the launch now says
    'diverged against the drive limit' and exits 4, as the pipeline calls the same run
    diverged. Bound: a 1 s lock-step run, ~8 s with start-up here; 120 s on a busy machine."""
    from avc_bringup.pipeline import RunConfig, run
    p = launch_cli(tmp_path, ros_env['ROS_DOMAIN_ID'], 'fir-benchmark', '--duration', '1',
                   '--run', 'method=eriksson')
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 4, out
    assert 'diverged against the drive limit' in out
    assert run(RunConfig(method='eriksson', duration_s=1.0, frame=100), progress=False).diverged


def test_a_node_started_alone_refuses_a_name_it_does_not_declare(ros_env, tmp_path) -> None:
    """`./avc run anc_controller controller_node --ros-args --params-file F`: a misspelled name
    in the controller's own section of F (or given with -p) is one line, exit 2, before the node
    runs (rclpy would ignore it and run on the default); the shared /** section may hold other
    nodes' names. Bound: the node's start-up (imports, rclpy init), < 30 s on a busy machine."""
    from avc_bringup.launcher import resolve_executable
    exe = resolve_executable('anc_controller', 'controller_node')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    frame_size: 100\n    mode: free\n'
                   'controller:\n  ros__parameters:\n    taps_ww: 4\n    mu_w: 0.01\n')
    for extra in (['--params-file', str(bad)], ['-p', 'mu_ww:=0.1']):
        p = subprocess.run([str(exe), '--ros-args', *extra], capture_output=True, text=True,
                           timeout=60)
        err = p.stderr.strip().splitlines()
        assert p.returncode == 2, p.stderr
        assert len(err) == 1 and 'Traceback' not in p.stderr, p.stderr
        name = 'taps_ww' if extra[0] == '--params-file' else 'mu_ww'
        assert f"unknown parameter '{name}'" in err[0] and 'did you mean' in err[0], err
