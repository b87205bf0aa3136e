"""Plots and a markdown summary of a recorded bag: ``./avc report BAG [--out DIR]``.

Writes into ``DIR`` (default ``BAG/report/``; a rosbag2 reader ignores the sub-directory):

* ``error.png``: the error e against the uncontrolled disturbance d over time;
* ``spectra.png``: Welch spectra (scipy.signal.welch) of d and e over the second half of the
  run, the mesh harmonics (gearbox) or the tone and its harmonics (FIR benchmark) marked;
* ``s_hat.png``: frequency response of the last spid/estimate against the plant's true secondary
  path (rebuilt from the stored run parameters) where known;
* ``monitors.png``: ||W|| and the probe gain over time (monitor/*), if recorded;
* ``report.md``: run parameters, counts, missed frames (gaps in first_sample and the plant's
  missed_frames), the attenuation per harmonic (:func:`avc_bringup.spectra.harmonic_table`).

matplotlib with the Agg backend (no display needed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from avc_bringup.bag_cli import BagData, open_bag
from avc_bringup.recorder import BagError

FRAME_TOPICS = ('plant/reference', 'plant/error', 'plant/disturbance', 'anc/control',
                'spid/probe', 'spid/error_w', 'actuator/drive')


def _run(bag: BagData) -> Any:
    from avc_bringup.player import run_config_from_bag
    try:
        return run_config_from_bag(bag)
    except (BagError, TypeError, ValueError):
        return None


def lines_of(bag: BagData, run: Any) -> tuple[float | None, list[int], str]:
    """(fundamental [Hz], harmonic orders, label) of the lines to mark."""
    if run is None:
        return None, [], ''
    if run.plant == 'fir-benchmark':
        orders = sorted({1, *(int(h) for h, _ in run.harmonics)})
        return float(run.tone_hz), orders, 'tone'
    try:
        from avc_bringup.pipeline import build_cores
        f_m = float(build_cores(run).plant.mesh_frequency)
        if run.speed_steps:  # the spectra are taken after the last step: its mesh frequency
            rpm0 = float(run.plant_options.get('rpm'))
            f_m *= float(max(run.speed_steps)[1]) / rpm0
        orders = [int(h) for h in run.plant_options.get('harmonics') or (1, 2, 3)]
        return f_m, [h for h in orders if h * f_m < run.fs / 2], 'mesh'
    except Exception:  # a plant without a mesh frequency: nothing marked
        return None, [], ''


def gaps(bag: BagData) -> dict[str, dict[str, int]]:
    """Per frame topic: frames, expected frames (from the first_sample span), missing."""
    out = {}
    for topic in FRAME_TOPICS:
        frames = bag.frames(topic)
        if not frames:
            continue
        starts = sorted(frames)
        n = len(next(iter(frames.values())))
        expected = (starts[-1] - starts[0]) // max(n, 1) + 1
        out[topic] = {'frames': len(starts), 'expected': expected,
                      'missing': expected - len(starts)}
    return out


def monitor_series(bag: BagData, name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(log time [s], value) of monitor/<name>, or None."""
    t = bag.topic(f'monitor/{name}')
    if t is None or not bag.messages[t]:
        return None
    msgs = bag.decoded(t)
    times = np.array([ts for ts, _ in bag.messages[t]], dtype=float) / 1e9
    return times, np.array([float(m.data) for m in msgs])


def make_report(bag_path: str | Path, out: str | Path | None = None) -> Path:
    """Write the plots and report.md; return the report.md path.

    :raises BagError: for a missing/corrupt bag or one without plant/error.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from scipy.signal import freqz, welch

    from avc_bringup import metrics, spectra
    bag = open_bag(bag_path)
    out = Path(out) if out is not None else bag.path / 'report'
    out.mkdir(parents=True, exist_ok=True)
    e, d = bag.signal('plant/error'), bag.signal('plant/disturbance')
    if e is None:
        raise BagError(f'bag {str(bag.path)!r} has no plant/error frames to report on')
    run = _run(bag)
    fs = float(bag.decoded('plant/error')[0].sample_rate)
    t = np.arange(len(e)) / fs
    md = [f'# Run report: `{bag.path}`', '']
    if run is not None:
        md += [f'plant **{run.plant}**, method **{run.method}**, frame N = {run.frame}, fs = '
               f'{run.fs:g} Hz, control {run.duration_s:g} s after {run.preid_s:g} s of '
               f'pre-identification, seed {run.seed}, mu_w = {run.mu_w:g}', '']
    # -- error vs disturbance ----------------------------------------------------------------
    fig, (ax, ax_db) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    if d is not None:
        ax.plot(t, d[:, 0], lw=0.6, label='d (uncontrolled)', color='0.6')
    ax.plot(t, e[:, 0], lw=0.6, label='e (controlled)', color='C0')
    ax.set_ylabel('signal')
    ax.set_title('error sensor 0: e vs d')
    ax.legend(loc='upper right')
    if d is not None:
        # power per 10 ms block, each from its own samples (a running sum would lose the
        # -250 dB of the FIR benchmark to cancellation)
        block = max(1, round(0.01 * fs))
        m = len(e) // block
        p_e = np.mean(np.square(e[:m * block]).reshape(m, block, -1), axis=(1, 2))
        p_d = np.mean(np.square(d[:m * block]).reshape(m, block, -1), axis=(1, 2))
        with np.errstate(divide='ignore', invalid='ignore'):
            ratio = 10.0 * np.log10(np.maximum(p_e, 1e-300) / p_d)
        ax_db.plot((np.arange(m) + 1) * block / fs, ratio, lw=0.9, color='C0')
        ax_db.axhline(-20.0, color='0.5', ls=':', lw=0.8)
    ax_db.set_ylabel('e² / d² per 10 ms [dB]')
    ax_db.set_xlabel('time [s]')
    ax_db.set_title('attenuation over time (all error sensors)')
    fig.tight_layout()
    fig.savefig(out / 'error.png', dpi=110)
    plt.close(fig)
    md += ['## Error before/after', '', '![e vs d](error.png)', '']
    if d is not None:
        pre = run.preid_samples if run is not None else 0
        att = metrics.attenuation_db(e[pre:], d[pre:])
        md += [f'attenuation over the last 20 % of the run: **{att:.2f} dB** '
               '(10 log10 of mean d² / mean e², all error sensors; positive = reduced)', '']
    # -- spectra --------------------------------------------------------------------------
    f0, orders, label = lines_of(bag, run)
    # second half of the run, or from the last speed step when that is later (one mesh
    # frequency in the window)
    start = settled = len(e) // 2
    if run is not None and run.speed_steps:
        step = run.preid_samples + round(max(run.speed_steps)[0] * run.fs)
        settled = step + round(1.0 * run.fs)  # after the step's transient, if 0.5 s remain
        start = max(start, settled if len(e) - settled >= round(0.5 * run.fs) else step)
    half = slice(min(start, len(e) - 256), None)
    span = ('second half of the run' if start == len(e) // 2 else
            'from 1 s after the last speed step' if start == settled else
            'after the last speed step')
    nper = min(4096, max(256, len(e[half]) // 4))
    fig, ax = plt.subplots(figsize=(9, 4))
    f, p_e = welch(e[half, 0], fs=fs, nperseg=min(nper, len(e[half])))
    if d is not None:
        _, p_d = welch(d[half, 0], fs=fs, nperseg=min(nper, len(d[half])))
        ax.semilogy(f, p_d, color='0.6', lw=0.8, label='d')
    ax.semilogy(f, p_e, color='C0', lw=0.8, label='e')
    for h in orders:
        if f0 is not None and h * f0 < fs / 2:
            ax.axvline(h * f0, color='C3', ls=':', lw=0.8)
            ax.text(h * f0, ax.get_ylim()[1], f'{h}x', color='C3', fontsize=7, va='top')
    ax.set_xlabel('frequency [Hz]')
    unit = 'unit' if run is None or run.plant == 'fir-benchmark' else '(m/s²)'
    ax.set_ylabel(f'PSD, first error sensor [{unit}²/Hz]')
    ax.set_title(f'Welch spectra, {span} ({label} lines marked)' if label
                 else f'Welch spectra, {span}')
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / 'spectra.png', dpi=110)
    plt.close(fig)
    md += ['## Spectra', '', '![spectra](spectra.png)', '']
    if d is not None and f0 is not None and orders:
        window = min(0.5, len(e[half]) / fs)
        rows = spectra.harmonic_table(e[half], d[half], fs, f0, orders, window_s=window)
        md += ['| harmonic | f [Hz] | sensor | A_d | A_e | attenuation [dB] | floor of e |',
               '|---|---|---|---|---|---|---|']
        for row in rows:
            for r in row:
                md.append(f'| {r.harmonic} | {r.frequency_hz:.1f} | {r.sensor} | '
                          f'{r.d_amplitude:.3e} | {r.e_amplitude:.3e} | '
                          f'{r.attenuation_db:.1f} | {r.e_floor:.1e} |')
        md.append('')
    # -- S-hat ----------------------------------------------------------------------------
    est = bag.estimates()
    if est:
        last = est[max(est)]
        s_true = None
        if run is not None:
            try:
                from avc_bringup.pipeline import build_cores
                s_true = build_cores(run).s_true
            except Exception:
                s_true = None
        fig, ax = plt.subplots(figsize=(9, 3.5))
        w, h_hat = freqz(last[0, 0], worN=1024, fs=fs)
        ax.plot(w, 20 * np.log10(np.abs(h_hat) + 1e-12), label='Ŝ (last spid/estimate)')
        if s_true is not None:
            _, h_true = freqz(np.asarray(s_true)[0, 0], worN=1024, fs=fs)
            ax.plot(w, 20 * np.log10(np.abs(h_true) + 1e-12), '--', label='S (true)')
            err = float(np.linalg.norm(h_hat - h_true) / max(np.linalg.norm(h_true), 1e-300))
            md_s = f'relative frequency-response error of Ŝ: {20 * np.log10(err + 1e-300):.1f} dB'
        else:
            md_s = 'true path unknown (recorded without a plant model)'
        ax.set_xlabel('frequency [Hz]')
        ax.set_ylabel('|S| [dB]')
        ax.set_title(f'secondary path, sensor 0 / actuator 0 (valid from sample {max(est)})')
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / 's_hat.png', dpi=110)
        plt.close(fig)
        md += ['## Secondary-path estimate', '', '![S-hat](s_hat.png)', '', md_s, '']
    # -- monitors -------------------------------------------------------------------------
    series = {name: monitor_series(bag, name) for name in ('w_norm', 'probe_gain')}
    series = {k: v for k, v in series.items() if v is not None}
    if series:
        fig, axes = plt.subplots(len(series), 1, figsize=(9, 2.5 * len(series)), sharex=True,
                                 squeeze=False)
        for ax, (name, (ts, vs)) in zip(axes[:, 0], series.items(), strict=True):
            ax.plot(ts, vs, '.-', lw=0.8)
            ax.set_ylabel({'w_norm': '‖W‖', 'probe_gain': 'probe gain'}[name])
        axes[-1, 0].set_xlabel('time [s] (log time)')
        fig.tight_layout()
        fig.savefig(out / 'monitors.png', dpi=110)
        plt.close(fig)
        md += ['## ‖W‖ and probe gain (monitor/*)', '', '![monitors](monitors.png)', '']
    # -- counts and misses ----------------------------------------------------------------
    md += ['## Frames and misses', '', '| topic | frames | expected | missing |',
           '|---|---|---|---|']
    for topic, g in gaps(bag).items():
        md.append(f'| {topic} | {g["frames"]} | {g["expected"]} | {g["missing"]} |')
    missed = monitor_series(bag, 'missed_frames')
    md += ['', f'plant missed_frames (monitor): {int(missed[1][-1]) if missed else "n/a"}', '']
    published = bag.metadata.get('published') or bag.metadata.get('recorded')
    if isinstance(published, dict):
        md += [f'counts at record time: {published}', '']
    path = out / 'report.md'
    path.write_text('\n'.join(md) + '\n')
    return path


def main(argv: list[str] | None = None) -> int:
    """``./avc report BAG [--out DIR]``."""
    p = argparse.ArgumentParser(prog='avc report', description='Plots and report.md of a bag.')
    p.add_argument('bag')
    p.add_argument('--out', default=None, help='output directory (default BAG/report)')
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        path = make_report(args.bag, args.out)
    except (BagError, OSError) as err:
        print(f'avc report: error: {err}', file=sys.stderr)
        return 2
    print(f'report: {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
