"""How much of the pick-and-place spread is chaos: the same sessions from a policy one ulp away.

Reruns the sessions of a finished ``torchdmp-pick-and-place`` run (``--baseline``) with every
shape weight and goal of the initial policy moved by one unit in the last place
(``--perturb-ulps``), then reports per experiment how often each outcome of the final
evaluation flips (held when the release starts, on the target shelf, standing) and how far
the final costs move, beside the spread between sessions. Resumable: the perturbed run keeps
the reproduction's checkpoints, and a killed run continues where it stopped.

    python scripts/sensitivity_pick_and_place.py --baseline runs/pick_and_place \\
        --out runs/sensitivity
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from torchdmp.tasks import cli

OUTCOMES = ("held", "on_shelf", "standing")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=cli.HelpFormatter
    )
    p.add_argument(
        "--baseline",
        type=Path,
        default=Path("runs/pick_and_place"),
        help="a finished torchdmp-pick-and-place run (its results.json)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/sensitivity"), help="output folder")
    p.add_argument("--ulps", type=int, default=1, help="units in the last place to move")
    p.add_argument(
        "--jobs", type=cli.integer(1), default=2, help="sessions run in parallel processes"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def compare(base: dict, moved: dict) -> dict:
    """Per experiment: outcome flips and final-cost changes, session by session (by seed)."""
    import numpy as np

    from torchdmp.tasks import statistics as st

    out = {}
    for name, b in base["experiments"].items():
        m = moved["experiments"].get(name)
        if m is None:
            continue
        seeds = [s for s in b["seeds"] if s in m["seeds"]]
        ib = {s: i for i, s in enumerate(b["seeds"])}
        im = {s: i for i, s in enumerate(m["seeds"])}
        row: dict = {"sessions": len(seeds)}
        for o in OUTCOMES:
            flips = sum(b["outcomes"][o][ib[s]] != m["outcomes"][o][im[s]] for s in seeds)
            row[f"{o}_flips"] = int(flips)
        delta = np.array([m["final_totals"][im[s]] - b["final_totals"][ib[s]] for s in seeds])
        row["final_cost_change"] = {
            "median_abs": float(np.median(np.abs(delta))),
            "max_abs": float(np.abs(delta).max()),
            "std": float(delta.std(ddof=1)) if len(delta) > 1 else math.nan,
        }
        row["between_sessions_std"] = float(np.std(b["final_totals"], ddof=1))
        row["perturbed_statistics"] = st.summary(m["final_totals"]) if len(seeds) > 1 else None
        row["baseline_statistics"] = b.get("statistics")
        out[name] = row
    return out


def markdown(table: dict, ulps: int) -> str:
    lines = [
        f"Initial policy moved by {ulps} ulp; final evaluation of each session against the "
        "unperturbed run",
        "",
        "| experiment | sessions | held flips | on-shelf flips | standing flips "
        "| final cost change, median / max | its std | std between sessions |",
        "|---|---:|---:|---:|---:|---|---:|---:|",
    ]
    for name, r in table.items():
        c = r["final_cost_change"]
        lines.append(
            f"| {name} | {r['sessions']} | {r['held_flips']} | {r['on_shelf_flips']} "
            f"| {r['standing_flips']} | {c['median_abs']:.3f} / {c['max_abs']:.3f} "
            f"| {c['std']:.3f} | {r['between_sessions_std']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    results = args.baseline / "results.json"
    if not results.is_file():
        parser().error(f"--baseline: {results} not found (run torchdmp-pick-and-place first)")
    if args.ulps == 0:
        parser().error("--ulps must not be 0")
    base = json.loads(results.read_text())
    from torchdmp.tasks import reproduce_pick_and_place as rpp

    config = base["config"]
    seeds = sorted({s for e in base["experiments"].values() for s in e["seeds"]})
    argv_run = [
        "--out", str(args.out / "perturbed"),
        "--experiments", *base["experiments"],
        "--seeds", *map(str, seeds),
        "--updates", str(config["n_updates"]),
        "--rollouts", str(config["n_rollouts"]),
        "--perturb-ulps", str(args.ulps),
        "--jobs", str(args.jobs),
        "--no-video", "--no-tensorboard",
    ]  # fmt: skip
    if args.no_progress:
        argv_run.append("--no-progress")
    t0 = time.perf_counter()
    code = rpp.main(argv_run)
    if code:
        return code
    moved = json.loads((args.out / "perturbed" / "results.json").read_text())
    table = compare(base, moved)
    out = {"ulps": args.ulps, "baseline": str(args.baseline), "experiments": table,
           "wall_s": time.perf_counter() - t0}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sensitivity.json").write_text(json.dumps(out, indent=1))
    (args.out / "sensitivity.md").write_text(markdown(table, args.ulps))
    print(markdown(table, args.ulps))
    print(f"wrote {args.out / 'sensitivity.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
