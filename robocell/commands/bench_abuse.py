"""`robocell bench abuse`: an honest client's recovery latency while an attacker floods each endpoint."""

from __future__ import annotations

import os
from pathlib import Path

from robocell.commands.output import write_json

#: The attack names of bench.abuse.ATTACKS (importing bench.abuse for the parser would load numpy into
#: every `robocell` command).
ATTACK_NAMES = ("plan_flood", "full_listing_flood", "train_flood", "oversized_request")


def register_bench(sub) -> None:
    parser = sub.add_parser("abuse", help="honest recovery p99, errors and service memory during floods")
    parser.add_argument("--seconds", type=float, default=8.0, help="honest measurement per phase (default 8)")
    parser.add_argument(
        "--outstanding", type=int, default=2000, help="queries the attacker keeps in flight (default 2000)"
    )
    parser.add_argument(
        "--only", choices=ATTACK_NAMES, action="append", default=None, metavar="ATTACK", help="run only this attack"
    )
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures as JSON here")
    parser.set_defaults(func=run)


def run(args) -> int:
    from robocell.bench.abuse import abuse
    from robocell.lfd.errors import InputError

    if args.seconds <= 0 or args.outstanding < 1:
        raise InputError("--seconds must be > 0 and --outstanding >= 1", field="--seconds", value=args.seconds)
    figures = abuse(seconds=args.seconds, attacks=tuple(args.only or ATTACK_NAMES), outstanding=args.outstanding)
    figures["cpu_count"] = os.cpu_count()
    figures["load_average"] = os.getloadavg()
    print(format_table(figures))
    write_json(args.json, figures, label="figures:")
    return 0


def format_table(figures: dict) -> str:
    quiet = figures["quiet_p99_ms"]
    lines = [
        f"honest RecoveryRequests, one at a time, {figures['seconds']:g} s per phase; services as processes on "
        f"{figures['cpu_count']} cores, load average {figures['load_average'][0]:.1f}",
        f"quiet: p50 {figures['quiet_p50_ms']:.2f} ms, p99 {quiet:.2f} ms ({figures['quiet_requests']} requests, "
        f"{figures['quiet_errors']} errors, {len(figures['quiet_p99_per_phase_ms'])} quiet phases, one before and "
        f"one after each attack; p99 per phase "
        + ", ".join(f"{p:.1f}" for p in figures["quiet_p99_per_phase_ms"])
        + " ms)",
        f"{'attack':<20} {'target':<12} {'p99 ms':>8} {'x quiet':>8} {'<= ms':>7} {'errors':>6} {'rss MB':>7} "
        f"{'<= MB':>6}  {'met':<4} attacker sent/ok/err",
    ]
    for name, attack in figures["attacks"].items():
        counts, met = attack["attacker"], attack["met"]
        missed = [what for what in ("p99", "errors", "memory") if not met[what]]
        lines.append(
            f"{name:<20} {attack['target']:<12} {attack['honest_p99_ms']:>8.2f} "
            f"{attack['honest_p99_ms'] / quiet:>8.2f} {attack['target_p99_ms']:>7.1f} {attack['honest_errors']:>6} "
            f"{attack['service_rss_mb']:>7.0f} {attack['target_rss_mb']:>6.0f}  "
            f"{'yes' if met['all'] else 'NO':<4} {counts.get('sent', 0)}/{counts.get('ok', 0)}/{counts.get('err', 0)}"
            + (f"  (missed: {', '.join(missed)})" if missed else "")
        )
    lines.append(
        f"targets per attack: honest p99 <= {figures['targets']['p99_factor']:g}x quiet, 0 honest errors, service "
        f"rss <= its quiet peak + {figures['targets']['flat_memory_mb']:g} MB "
        "(quiet rss MB: " + ", ".join(f"{k} {v:.0f}" for k, v in figures["quiet_rss_mb"].items()) + ")"
    )
    return "\n".join(lines)
