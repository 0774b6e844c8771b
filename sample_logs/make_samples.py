"""Remake the bundled sample logs, deterministically (same code, same bytes).

Usage, from the repository root (no install needed)::

    python sample_logs/make_samples.py

Writes ``sample_logs/corridor.mcap`` and ``sample_logs/corridor.mcap.truth.json`` through the
library (``ratkf_cli.simulate.simulate``), the same code path as
``ratkf simulate sample_logs/corridor.mcap --jpeg-quality 85 --force``.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate  # noqa: E402

#: Size limit of one bundled sample (log + truth), bytes.
MAX_BYTES = 8_000_000

SAMPLES = {
    "corridor.mcap": SimulateConfig(
        out=HERE / "corridor.mcap",
        scenario=CorridorScenario(seconds=10.0, fps=10.0, seed=0),
        format="mcap",
        jpeg_quality=85,
        overwrite=True,
    ),
}


def main() -> int:
    """Write every sample; exit status 1 if one is over :data:`MAX_BYTES`."""
    status = 0
    for name, config in SAMPLES.items():
        s = simulate(config)
        total = s.size_bytes + s.truth_path.stat().st_size
        print(
            f"{name}: {s.frames} frames, {s.odometry} odometry, {s.duration_s:.2f} s, "
            f"{s.size_bytes / 1e6:.2f} MB (+ truth {s.truth_path.stat().st_size / 1e3:.0f} kB), "
            f"render {s.render_ms:.0f} ms/frame"
        )
        if total > MAX_BYTES:
            print(f"{name}: {total} bytes is over the {MAX_BYTES} byte limit", file=sys.stderr)
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
