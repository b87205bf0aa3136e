"""Measure a DAQ backend's output -> input latency through a loopback (cable or JACK ports).

Outputs j are wired to inputs j (a cable on a rig; ``jack_connect PortAudio:out_j
PortAudio:in_j`` on a JACK server). The bridge's own loop is run (read a frame, write a frame):
zeros, then a known pseudo-random sequence per channel (multiples of 2^-8 in [-0.5, 0.5], exact in
float32), then zeros. The lag is where the sequence reappears in the inputs, counted from its
position in the written stream; ``exact`` says whether it came back sample for sample.

In the bridge's terms: a drive written after input frame m comes back at input frame
m + lag / N + 1, so the I/O delay the identification must absorb is d = lag / N + 1 frames.

Command line (prints one JSON line)::

    python -m actuator_driver.latency --backend portaudio --device system --channels 2 \\
        --fs 10000 --frame 100 [--jack-connect]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from actuator_driver.backends import BackendError


@dataclass
class LatencyResult:
    """Output of :func:`measure_latency`."""

    lag_samples: list[int]  # per channel; -1 if the sequence was not found
    exact: list[bool]  # per channel: every sample of the sequence came back unchanged
    frame_size: int
    io_delay_frames: list[float]  # lag / N + 1
    status: dict[str, Any]


def test_signal(frames: int, n: int, channels: int, seed: int = 0) -> np.ndarray:
    """(frames * n, channels) exact float32 values, multiples of 2^-8 in [-0.5, 0.5]."""
    rng = np.random.default_rng(seed)
    return rng.integers(-128, 129, size=(frames * n, channels)) / 256.0


def measure_latency(backend: Any, frames: int = 60, signal_frames: int = 10,
                    lead_frames: int = 10, connect: Any = None,
                    seed: int = 0) -> LatencyResult:
    """Run the bridge's loop on ``backend`` and find the test sequence in its inputs.

    :param backend: a started-to-be Backend with as many inputs as outputs (wired 1:1).
    :param frames: frames in all.
    :param signal_frames: frames of the test sequence.
    :param lead_frames: zero frames before it.
    :param connect: called once the stream runs (e.g. jack_connect), before the sequence.
    """
    n, c = backend_n(backend), backend.num_outputs
    seq = test_signal(signal_frames, n, c, seed)
    written = np.zeros((frames * n, c))
    written[lead_frames * n:(lead_frames + signal_frames) * n] = seq
    got = []
    backend.start()
    try:
        if connect is not None:
            connect()
        backend.resync()  # blocks queued meanwhile would show as latency that is not the device's
        for m in range(frames):
            got.append(backend.read().inputs[:, :c])
            backend.write(written[m * n:(m + 1) * n])
    finally:
        backend.write(np.zeros((n, c)))
        backend.stop()
        backend.close()
    inputs = np.vstack(got)
    lags, exact = [], []
    for ch in range(c):
        start = lead_frames * n
        lag = _find(inputs[:, ch], seq[:, ch])
        lags.append(-1 if lag < 0 else lag - start)
        exact.append(lag >= 0 and bool(np.array_equal(inputs[lag:lag + len(seq), ch],
                                                      seq[:, ch])))
    return LatencyResult(lags, exact, n, [lag / n + 1 if lag >= 0 else -1.0 for lag in lags],
                         backend.status())


def backend_n(backend: Any) -> int:
    """The backend's frame size N."""
    return int(backend.n)


def _find(x: np.ndarray, seq: np.ndarray) -> int:
    """Index of ``seq`` in ``x`` by cross-correlation (-1 if there is no clear peak)."""
    if len(x) < len(seq):
        return -1
    corr = np.correlate(x, seq, mode='valid')
    k = int(np.argmax(corr))
    return k if corr[k] > 0.5 * float(seq @ seq) else -1


def _jack_connect(channels: int) -> None:
    for ch in range(channels):
        subprocess.run(['jack_connect', f'PortAudio:out_{ch}', f'PortAudio:in_{ch}'],
                       check=True, capture_output=True, timeout=10)


def main(argv: list[str] | None = None) -> int:
    """``python -m actuator_driver.latency``: print the LatencyResult as JSON."""
    p = argparse.ArgumentParser(prog='python -m actuator_driver.latency',
                                description=__doc__.split('\n\n')[0])
    p.add_argument('--backend', choices=('portaudio',), default='portaudio')
    p.add_argument('--device', default=None, help='PortAudio device (name or index)')
    p.add_argument('--channels', type=int, default=1)
    p.add_argument('--fs', type=float, default=10_000.0)
    p.add_argument('--frame', type=int, default=100)
    p.add_argument('--frames', type=int, default=60)
    p.add_argument('--prefill-frames', type=int, default=1)
    p.add_argument('--jack-connect', action='store_true',
                   help='connect PortAudio:out_j to PortAudio:in_j once the stream runs')
    args = p.parse_args(argv)
    from actuator_driver.backends.portaudio import PortAudioBackend
    device: Any = int(args.device) if args.device and args.device.isdigit() else args.device
    try:
        be = PortAudioBackend(args.fs, args.frame, args.channels, args.channels, device=device,
                              prefill_frames=args.prefill_frames)
        res = measure_latency(be, args.frames, connect=(lambda: _jack_connect(args.channels))
                              if args.jack_connect else None)
    except (BackendError, subprocess.CalledProcessError) as err:
        print(f'latency: error: {err}', file=sys.stderr)
        return 2
    print(json.dumps(asdict(res)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
