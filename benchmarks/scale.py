"""``ratkf run`` on simulated logs of 1, 10 and 30 minutes: output, memory and time per image.

Usage::

    python benchmarks/scale.py [--minutes 1 10 30] [--fps 5] [--resolution 320x240]
                               [--dir /tmp/ratkf-scale] [--method rational]...

The logs are ``ratkf simulate --scenario loop`` logs (laps of a ring corridor, JPEG
images, odometry at 50 Hz), made once into ``--dir`` and reused when present (their
names hold every parameter). For each length, ``ratkf run`` (every output) runs twice in
a child process, with the input copied and with ``--no-copy-input``, and the script
prints per length: images, landmarks, output bytes per image (both runs), peak RSS
(the child's own ``ru_maxrss``, from ``os.wait4``) and the image rate over the first
and the last tenth of the log (wall clock, from the run's progress callback; the images
of a simulated log are evenly spaced, so a tenth of the log time is a tenth of them).
The last lines give the ratios of the longest log to the shortest: issue 18 asks output
bytes per image within 1.2x, peak RSS within 1.25x and a last-tenth rate of at least 0.9x
the first tenth's. The machine's load (``os.getloadavg``) is printed with each run, as
its timings move with it; so are the main thread's user-space instructions per image
over the first and the last tenth (``thread_instructions.py``, Linux), which it does
not move: the work per image of the thread that runs the filters and the output.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))  # thread_instructions


def log_path(directory: Path, minutes: float, fps: float, width: int, height: int) -> Path:
    """Where the log of these parameters lives in ``directory``."""
    return directory / f"loop-{minutes:g}min-{fps:g}fps-{width}x{height}.mcap"


def make_log(path: Path, minutes: float, fps: float, width: int, height: int) -> float:
    """Simulate the loop log (and its truth file) at ``path``; returns the seconds taken.

    In a fresh interpreter: a child forked from a process that simulated an hour of images
    would report that process's peak RSS as its own (Linux carries ``ru_maxrss`` over
    ``fork`` and ``exec``).
    """
    cmd = [sys.executable, "-m", "ratkf_cli", "simulate", str(path), "--scenario", "loop",
           "--seconds", f"{60.0 * minutes:g}", "--fps", f"{fps:g}",
           "--resolution", f"{width}x{height}", "--force"]  # fmt: skip
    t0 = time.perf_counter()
    subprocess.run(
        cmd, check=True, stdout=subprocess.DEVNULL, env=dict(os.environ, PYTHONPATH=str(ROOT))
    )
    return time.perf_counter() - t0


def child(log: Path, out: Path, methods: list[str], copy_input: bool) -> None:
    """Run ``ratkf run`` in this process and print its figures as JSON (the child side)."""
    from ratkf_cli.cli.run import build_run_config
    from ratkf_cli.pipeline import run

    config = build_run_config(
        log,
        out,
        force=True,
        methods=tuple(methods),
        init_depth=3.0,
        init_depth_sigma=None,
        pixel_sigma=1.0,
        camera_topic=None,
        pose_topic=None,
        extrinsics=None,
        max_features=300,
        map_every=None,
        max_pose_gap=0.5,
        no_copy_input=not copy_input,
    )
    marks: dict[str, float] = {}
    cpu: dict[str, float] = {}
    instructions: dict[str, float] = {}
    try:
        from thread_instructions import ThreadInstructions

        counter: ThreadInstructions | None = ThreadInstructions()
    except OSError:
        counter = None

    def progress(done_ns: int, total_ns: int) -> None:
        now, used = time.perf_counter(), time.process_time()  # CPU: every thread
        count = float(counter.read()) if counter is not None else 0.0  # the main thread's
        for value, into in ((now, marks), (used, cpu), (count, instructions)):
            into.setdefault("start", value)
            if done_ns >= 0.1 * total_ns:
                into.setdefault("first_tenth", value)
            if done_ns >= 0.2 * total_ns:
                into.setdefault("second_tenth", value)
            if done_ns < 0.9 * total_ns:
                into["last_tenth_start"] = value
            into["last_message"] = value

    t0 = time.perf_counter()
    summary = run(config, progress)
    elapsed = time.perf_counter() - t0
    images = summary.images_processed
    print(
        json.dumps(
            {
                "images": images,
                "landmarks": sum(m.landmarks for m in summary.methods.values()),
                "out_bytes": out.stat().st_size,
                "elapsed_s": elapsed,
                "first_rate": 0.1 * images / (marks["first_tenth"] - marks["start"]),
                "last_rate": 0.1 * images / (marks["last_message"] - marks["last_tenth_start"]),
                "final_s": t0 + elapsed - marks["last_message"],
                # CPU ms per image: steadier than the rate on a shared machine
                "first_cpu_ms": 1e3 * (cpu["first_tenth"] - cpu["start"]) / (0.1 * images),
                "last_cpu_ms": 1e3
                * (cpu["last_message"] - cpu["last_tenth_start"])
                / (0.1 * images),
                # millions of the main thread's instructions per image (None: no counter)
                "first_minstr": None
                if counter is None
                else 1e-6 * (instructions["first_tenth"] - instructions["start"]) / (0.1 * images),
                "second_minstr": None
                if counter is None
                else 1e-6
                * (instructions["second_tenth"] - instructions["first_tenth"])
                / (0.1 * images),
                "last_minstr": None
                if counter is None
                else 1e-6
                * (instructions["last_message"] - instructions["last_tenth_start"])
                / (0.1 * images),
            }
        )
    )


def measure(log: Path, methods: list[str], copy_input: bool) -> dict[str, Any]:
    """Run :func:`child` in a fresh interpreter; its figures and its own peak RSS."""
    out = log.with_name(f"{log.stem}.out{'' if copy_input else '-nocopy'}.mcap")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(log), str(out)]
    cmd += [f"--method={m}" for m in methods]
    if not copy_input:
        cmd.append("--no-copy-input")
    load_before = os.getloadavg()[0]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, env=dict(os.environ, PYTHONPATH=str(ROOT)), text=True
    )
    assert proc.stdout is not None
    text = proc.stdout.read()
    _pid, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"ratkf run on {log} failed (exit {proc.returncode})")
    figures: dict[str, Any] = json.loads(text.strip().splitlines()[-1])
    figures["maxrss_mib"] = usage.ru_maxrss / 1024
    figures["load"] = (load_before + os.getloadavg()[0]) / 2
    out.unlink(missing_ok=True)
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[1.0, 10.0, 30.0])
    parser.add_argument("--fps", type=float, default=5.0)
    parser.add_argument("--resolution", default="320x240", help="WIDTHxHEIGHT")
    parser.add_argument("--dir", type=Path, default=Path("/tmp/ratkf-scale"))
    parser.add_argument("--method", action="append", default=None)
    parser.add_argument(
        "--input",
        choices=("both", "copied", "not"),
        default="both",
        help="runs per log: with the input copied, with --no-copy-input, or both",
    )
    parser.add_argument("--child", nargs=2, type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--no-copy-input", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    methods = args.method or ["rational"]
    if args.child:
        child(args.child[0], args.child[1], methods, not args.no_copy_input)
        return
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    args.dir.mkdir(parents=True, exist_ok=True)
    print(
        f"# {platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d %H:%M')}, loop scenario {args.fps:g} fps {width}x{height} "
        f"JPEG, methods {methods}, logs in {args.dir}"
    )
    rows = []
    for minutes in sorted(args.minutes):
        log = log_path(args.dir, minutes, args.fps, width, height)
        if not log.exists():
            took = make_log(log, minutes, args.fps, width, height)
            print(f"# simulated {log.name} in {took:.0f} s ({log.stat().st_size / 1e6:.0f} MB)")
        copied = measure(log, methods, True) if args.input != "not" else None
        bare = measure(log, methods, False) if args.input != "copied" else None
        copied, bare = copied or bare, bare or copied  # one run: it stands for both
        assert copied is not None and bare is not None
        rows.append((minutes, log.stat().st_size, copied, bare))
        print(
            f"# {minutes:g} min: run {copied['elapsed_s']:.0f} s (load {copied['load']:.1f}), "
            f"--no-copy-input {bare['elapsed_s']:.0f} s (load {bare['load']:.1f}); CPU ms "
            f"per image, first / last tenth: {copied['first_cpu_ms']:.1f} / "
            f"{copied['last_cpu_ms']:.1f}, --no-copy-input {bare['first_cpu_ms']:.1f} / "
            f"{bare['last_cpu_ms']:.1f}",
            flush=True,
        )
    head = (
        f"{'minutes':>7}{'images':>8}{'landmarks':>10}{'in B/img':>10}{'out B/img':>10}"
        f"{'nocopy B/img':>13}{'RSS MiB':>9}{'nocopy RSS':>11}{'first img/s':>12}"
        f"{'last img/s':>11}{'last/first':>11}{'load':>6}"
    )
    print(head)
    for minutes, in_bytes, c, b in rows:
        n = c["images"]
        print(
            f"{minutes:>7g}{n:>8}{c['landmarks']:>10}{in_bytes / n:>10.0f}"
            f"{c['out_bytes'] / n:>10.0f}{b['out_bytes'] / b['images']:>13.0f}"
            f"{c['maxrss_mib']:>9.1f}{b['maxrss_mib']:>11.1f}{c['first_rate']:>12.1f}"
            f"{c['last_rate']:>11.1f}{c['last_rate'] / c['first_rate']:>11.2f}{c['load']:>6.1f}"
        )
    if len(rows) > 1:
        (m0, _, c0, b0), (m1, _, c1, b1) = rows[0], rows[-1]

        def per_image(r: dict[str, Any]) -> float:
            return float(r["out_bytes"]) / float(r["images"])

        print(
            f"# {m1:g} min / {m0:g} min: output bytes per image "
            f"{per_image(c1) / per_image(c0):.3f} "
            f"(input copied), {per_image(b1) / per_image(b0):.3f} (--no-copy-input) [<= 1.2]; "
            f"peak RSS {c1['maxrss_mib'] / c0['maxrss_mib']:.3f} (copied), "
            f"{b1['maxrss_mib'] / b0['maxrss_mib']:.3f} (not) [<= 1.25]"
        )
        for minutes, _, c, b in rows:
            print(
                f"# {minutes:g} min: last-tenth / first-tenth image rate "
                f"{c['last_rate'] / c['first_rate']:.2f} (copied), "
                f"{b['last_rate'] / b['first_rate']:.2f} (not) [>= 0.9]; by CPU time per "
                f"image {c['first_cpu_ms'] / c['last_cpu_ms']:.2f} (copied), "
                f"{b['first_cpu_ms'] / b['last_cpu_ms']:.2f} (not)"
            )
            if c["first_minstr"] is not None and b["first_minstr"] is not None:
                print(
                    f"# {minutes:g} min: main-thread instructions per image, first / last "
                    f"tenth: {c['first_minstr']:.2f} / {c['last_minstr']:.2f} M (copied), "
                    f"{b['first_minstr']:.2f} / {b['last_minstr']:.2f} M (not); "
                    f"first / last {c['first_minstr'] / c['last_minstr']:.3f} (copied), "
                    f"{b['first_minstr'] / b['last_minstr']:.3f} (not) [>= 0.9]; the second "
                    f"tenth (past the start's imports) / last "
                    f"{c['second_minstr'] / c['last_minstr']:.3f} (copied), "
                    f"{b['second_minstr'] / b['last_minstr']:.3f} (not)"
                )


if __name__ == "__main__":
    main()
