"""`robocell bench peers`: robocell against the installed peer libraries (extra `robocell[peers]`)."""

from __future__ import annotations

import sys
from pathlib import Path

from robocell.commands.output import write_json
from robocell.data import RAIL_P01_DIR


def register_bench(sub) -> None:
    p = sub.add_parser("peers", help="GMM fit, GMR and ProMP conditioning against gmr and movement_primitives")
    p.add_argument("--data", type=Path, default=RAIL_P01_DIR / "reaching", help="folder of CSV demos of one task")
    p.add_argument("--repeats", type=int, default=20, help="runs of each step; the best is reported")
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.set_defaults(func=run_peers)


def run_peers(args) -> int:
    from threadpoolctl import threadpool_limits

    from robocell.bench.peers import peers

    print("timing robocell and the installed peers, interleaved, one BLAS thread ...", file=sys.stderr, flush=True)
    with threadpool_limits(limits=1):
        result = peers(args.data, repeats=args.repeats)
    for step, times in result["steps"].items():
        print(step)
        fastest_peer = min((ms for name, ms in times.items() if not name.startswith("robocell")), default=None)
        for name, ms in times.items():
            ratio = "" if fastest_peer is None else f"   {ms / fastest_peer:5.2f}x the fastest peer"
            print(f"  {name:<30} {ms:9.3f} ms{ratio}")
    if result["ratios"]:
        worst = max(result["ratios"].values())
        verdict = "met" if result["target_met"] else "NOT met"
        print(
            f"target: robocell at least as fast as the fastest peer on every step: {verdict} "
            f"(largest ratio {worst:.2f}x)"
        )
    if result["missing"]:
        print(f"not installed, not timed: {', '.join(result['missing'])} (pip install 'robocell[peers]')")
    write_json(args.json, result)
    return 0
