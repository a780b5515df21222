"""Benchmark: the wall time of ``torchdmp-viapoint`` with its defaults, and its phases.

Runs the command in a fresh process into a temporary folder (``--no-progress``, every other
option at its default: 4 strategies × 5 seeds × 40 updates, 2 worker processes, TensorBoard
with figures) ``--repeats`` times, and reports per run:

* **wall**: the whole command, as a user waits for it;
* **sessions**: the learning sessions (what the command prints), including the
  checkpoints and the TensorBoard events and figures;
* **results and figures**: results.json and the three PNG figures;
* **start-up**: the rest: the interpreter, the imports (torch, matplotlib, TensorBoard),
  the argument checks and the worker processes.

Also times ``--fingerprint`` (which the README quotes). Writes JSON (default
runs/bench_viapoint.json).

    python scripts/bench_viapoint.py --out runs/bench_viapoint.json
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_WALL_S = 10.0
_PHASES = re.compile(
    r"in (?P<internal>[0-9.]+) s \(sessions (?P<sessions>[0-9.]+) s, results and figures "
    r"(?P<figures>[0-9.]+) s\)"
)
_COMMAND = [sys.executable, "-m", "torchdmp.tasks.reproduce_viapoint"]


def one_run(extra: list[str]) -> dict[str, float]:
    """Wall seconds and phases of one run of the command with ``extra`` options."""
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        done = subprocess.run(
            [*_COMMAND, "--out", str(Path(folder) / "out"), "--no-progress", *extra],
            capture_output=True,
            text=True,
            check=False,
        )
        wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"torchdmp-viapoint failed ({done.returncode}):\n{done.stderr}")
    found = _PHASES.search(done.stdout)
    row = {"wall_s": wall}
    if found is not None:
        sessions, figures = float(found["sessions"]), float(found["figures"])
        row.update(
            sessions_s=sessions,
            results_and_figures_s=figures,
            start_up_s=wall - float(found["internal"]),
        )
    fingerprint = re.search(r"fingerprint ([0-9a-f]{16})", done.stdout)
    if fingerprint is not None:
        row["fingerprint"] = fingerprint[1]  # type: ignore[assignment]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/bench_viapoint.json"))
    parser.add_argument("--repeats", type=int, default=1, help="runs of the defaults (>= 1)")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    runs = [one_run([]) for _ in range(args.repeats)]
    fingerprint = one_run(["--fingerprint"])
    wall = statistics.median(r["wall_s"] for r in runs)
    for i, r in enumerate(runs):
        phases = ", ".join(f"{k[:-2].replace('_', ' ')} {v:.1f} s" for k, v in r.items())
        print(f"run {i + 1}: {phases}")
    print(
        f"torchdmp-viapoint (defaults): {wall:.1f} s wall, median of {len(runs)} (target ≤ "
        f"{TARGET_WALL_S:g} s): {'met' if wall <= TARGET_WALL_S else 'NOT met'}; "
        f"--fingerprint: {fingerprint.get('fingerprint')} in {fingerprint['wall_s']:.1f} s"
    )
    result = {
        "machine": {"cpus": os.cpu_count(), "load_average": os.getloadavg()},
        "runs": runs,
        "median_wall_s": wall,
        "target_wall_s": TARGET_WALL_S,
        "fingerprint": fingerprint,
    }
    from torchdmp.checkpoint import atomic_write_json

    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
