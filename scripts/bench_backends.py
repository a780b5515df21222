"""Benchmark: the overhead of ``--backend ray`` per learning session, beside the local pool.

Runs the via-point reproduction three times on the same small plan (``--seeds`` × 4
strategies, ``--updates`` each, TensorBoard off) into fresh folders: ``--jobs 1``, the local
pool (``--jobs 2``) and a Ray instance started by the run (``--backend ray --jobs 2``), and
prints the wall times, the Ray run's extra time and that per session. The three
``results.json`` must be byte-identical (checked).

    python scripts/bench_backends.py --seeds 0 1 2 3 4 --updates 2
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STRATEGIES = ["shape", "goal", "greedy", "hierarchical"]


def run(out: Path, seeds: list[int], updates: int, *extra: str) -> float:
    cmd = [
        sys.executable, "-m", "torchdmp.tasks.reproduce_viapoint", "--out", str(out),
        "--seeds", *map(str, seeds), "--strategies", *STRATEGIES, "--updates", str(updates),
        "--no-tensorboard", "--no-progress", *extra,
    ]  # fmt: skip
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="seeds")
    parser.add_argument("--updates", type=int, default=2, help="PI² updates per session")
    parser.add_argument(
        "--out", type=Path, default=Path("runs/bench_backends.json"), help="JSON output"
    )
    args = parser.parse_args()
    if args.updates < 1 or any(s < 0 for s in args.seeds):
        parser.error("--updates must be >= 1 and --seeds >= 0")
    sessions = len(args.seeds) * len(STRATEGIES)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        times = {}
        for name, extra in (
            ("jobs 1", ("--jobs", "1")),
            ("local pool, jobs 2", ("--jobs", "2")),
            ("ray, jobs 2", ("--jobs", "2", "--backend", "ray")),
        ):
            times[name] = run(root / name.replace(" ", "_"), args.seeds, args.updates, *extra)
            print(f"{name:>20}: {times[name]:6.1f} s for {sessions} sessions", flush=True)
        outs = [(root / n.replace(" ", "_") / "results.json").read_bytes() for n in times]
        identical = all(o == outs[0] for o in outs)
    extra = times["ray, jobs 2"] - times["local pool, jobs 2"]
    print(
        f"Ray's extra time: {extra:.1f} s in all, {extra / sessions:.2f} s per session "
        f"(including starting Ray); results.json identical: {identical}"
    )
    result = {
        "sessions": sessions,
        "updates": args.updates,
        "seconds": times,
        "ray_extra_seconds": extra,
        "ray_extra_seconds_per_session": extra / sessions,
        "results_identical": identical,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    if not identical:
        sys.exit("results.json differ between the backends")


if __name__ == "__main__":
    main()
