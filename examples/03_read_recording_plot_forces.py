"""Plot the estimated and the true palm forces of a recording

`read_episode` turns an MCAP episode into numpy arrays, one `Series` per channel. This
example takes two of them: the controller's sensorless estimate of the environment's wrench
on each palm (a momentum observer on the joint torques, ``/control/palm_wrench_estimate``,
in pelvis axes) and the simulator's ground-truth contact force on each hand
(``/truth/palm_force``, world axes; a real robot does not have it). Because the two are in
different frames, the example compares their magnitudes |f| [N]. It draws them over time
into a PNG (with Pillow: matplotlib is not a dependency of hmc_app), prints a short table,
and prints the estimate's error while each hand is in contact.

Give it a recording, such as the one example 02 wrote. Without one it first records a
lift_bottle episode, as example 02 does.

Run:
    .venv/bin/python examples/03_read_recording_plot_forces.py [RECORDING.mcap] [--out DIR] [--every 0.5]
        [--max-seconds 4]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from hmc_app.record import read_episode

COLORS = {"estimated": (31, 119, 180), "true": (230, 120, 20)}


def nice_step(span: float, ticks: int = 4) -> float:
    """A round tick spacing (1, 2 or 5 times a power of ten) giving about `ticks` ticks."""
    raw = span / ticks
    power = 10.0 ** np.floor(np.log10(raw))
    return float(min((m * power for m in (1, 2, 5, 10) if m * power >= raw), default=10 * power))


def plot(t: np.ndarray, curves: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    """One panel per hand, |f| [N] against time [s]: a plain line plot drawn with Pillow."""
    width, panel, margin = 900, 240, 50
    image = Image.new("RGB", (width, len(curves) * panel + 30), "white")
    draw = ImageDraw.Draw(image)
    top = max(1.0, max(float(c.max()) for hand in curves.values() for c in hand.values())) * 1.1
    span = max(float(t[-1] - t[0]), 1e-9)
    x = margin + (t - t[0]) / span * (width - 2 * margin)
    for row, (hand, lines) in enumerate(curves.items()):
        y0, y1 = row * panel + 20, (row + 1) * panel - 10  # the panel's top and its zero line
        draw.rectangle([margin, y0, width - margin, y1], outline="black")
        for value in np.arange(0.0, top, nice_step(top)):
            y = y1 - value / top * (y1 - y0)
            draw.line([margin - 4, y, margin, y], fill="black")
            draw.text((4, y - 6), f"{value:g} N", fill="black")
        for second in np.arange(0.0, span, nice_step(span, 8)):
            xs = margin + second / span * (width - 2 * margin)
            draw.line([xs, y1, xs, y1 + 4], fill="black")
            draw.text((xs - 8, y1 + 5), f"{t[0] + second:g}", fill="black")
        draw.text((margin + 6, y0 + 4), f"{hand} palm |f|", fill="black")
        for k, (name, values) in enumerate(lines.items()):
            draw.line(list(zip(x, y1 - values / top * (y1 - y0))), fill=COLORS[name], width=2)
            draw.text((width - margin - 150, y0 + 4 + 14 * k), name, fill=COLORS[name])
    draw.text((width // 2 - 20, len(curves) * panel + 12), "time [s]", fill="black")
    image.save(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recording", nargs="?", type=Path, help="an episode .mcap (default: record one first)")
    parser.add_argument("--out", type=Path, default=None, help="folder for the PNG (default: a new temp dir)")
    parser.add_argument("--every", type=float, default=0.5, help="table row spacing [s]")
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=None,
        help="without a recording: cut the one recorded after this much simulated time [s]",
    )
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="hmc_example_03_"))
    out.mkdir(parents=True, exist_ok=True)
    recording = args.recording
    if recording is None:
        from hmc_app.demos import run_episode

        recording = run_episode("lift_bottle", "multi", "seen", 0, out=out, max_time=args.max_seconds).path
        if recording is None:  # run_episode records only where the recorder is installed
            raise SystemExit("no recorder here to record an episode with: pass --recording FILE.mcap")
        print(f"recorded: {recording}")

    episode = read_episode(recording)
    estimate, truth = episode.wrench_estimate, episode.force_truth
    t = estimate.time
    curves = {
        hand: {"estimated": np.linalg.norm(estimate[hand][:, :3], axis=1), "true": np.linalg.norm(truth[hand], axis=1)}
        for hand in ("left", "right")
    }
    png = out / f"{Path(recording).stem}_palm_forces.png"
    plot(t, curves, png)

    print(f"{episode.meta['task']} seed {episode.meta['seed']}, {episode.duration:.2f} s, success {episode.success}")
    print(f"{'t [s]':>7s} {'left est':>9s} {'left true':>9s} {'right est':>9s} {'right true':>10s}  [N]")
    for i in np.searchsorted(t, np.arange(t[0], t[-1], args.every)):
        print(
            f"{t[i]:7.2f} "
            + " ".join(f"{curves[h][k][i]:9.2f}" for h in ("left", "right") for k in ("estimated", "true"))
        )
    for hand, c in curves.items():
        contact = c["true"] > 1.0  # [N]
        error = np.abs(c["estimated"] - c["true"])[contact]
        summary = f"mean {error.mean():.2f} N, median {np.median(error):.2f} N" if contact.any() else "-"
        print(f"{hand} palm in contact {contact.mean():.0%} of ticks; there, | |f_est| - |f_true| |: {summary}")
    print(f"plot: {png}")


if __name__ == "__main__":
    main()
