"""`robocell bench latency`, `robocell bench steps` and `robocell bench load`: RecoveryRequest round trips over
real loopback Zenoh (the harnesses are robocell.bench.services and robocell.bench.answer_steps)."""

from __future__ import annotations

from pathlib import Path

from robocell.commands.output import write_json
from robocell.schemas import METHOD_NAMES


def register_bench(sub) -> None:
    p = sub.add_parser("latency", help="RecoveryRequest round trips from 1 and 4 clients over loopback Zenoh")
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.add_argument("--requests", type=int, default=1000, help="requests per client (default 1000)")
    p.add_argument("--clients", type=int, nargs="+", default=[1, 4], help="client counts to run (default 1 4)")
    p.add_argument("--via", type=int, default=10, help="via-points per request (default 10)")
    p.add_argument("--points", type=int, default=100, help="query grid length (default 100)")
    p.add_argument("--method", default="mpgpr", choices=METHOD_NAMES, help="planner asked for (default mpgpr)")
    p.add_argument(
        "--reply-encoding",
        default="packed",
        choices=("packed", "json"),
        help="reply encoding the measured requests ask for (default packed; plain JSON runs beside it)",
    )
    p.add_argument(
        "--positions-only", action="store_true", help="learn the skill without its orientations (positions only)"
    )
    p.add_argument(
        "--idle-requests",
        type=int,
        default=20,
        help="one client's RobocellClient requests after an idle gap each, as after nominal work (default 20; 0: none)",
    )
    p.add_argument("--idle-gap", type=float, default=0.5, help="seconds between those requests (default 0.5)")
    p.add_argument(
        "--cpu-latency-us",
        type=int,
        default=None,
        metavar="US",
        help="run every phase again, right after, with the CPUs' wake-up latency held at US microseconds (as "
        "robocell up --cpu-latency-us), and print both side by side",
    )
    p.set_defaults(func=run_latency)
    steps = sub.add_parser(
        "steps",
        help="where one recovery answer's time goes: each step of the service and the client, and the transport",
    )
    steps.add_argument("--requests", type=int, default=1000, help="requests of the one client (default 1000)")
    steps.add_argument("--via", type=int, default=10, help="via-points per request (default 10)")
    steps.add_argument("--points", type=int, default=100, help="query grid length (default 100)")
    steps.add_argument("--method", default="mpgpr", choices=METHOD_NAMES, help="planner asked for (default mpgpr)")
    steps.add_argument("--reply-encoding", default="packed", choices=("packed", "json"), help="default packed")
    steps.add_argument("--json", type=Path, help="write the figures as JSON here")
    steps.set_defaults(func=run_steps)
    load = sub.add_parser("load", help="concurrent recovery clients for S seconds: throughput, latency, errors, memory")
    load.add_argument("--clients", type=int, default=4, help="concurrent client processes (default 4)")
    load.add_argument("--seconds", type=float, default=10.0, help="measured duration (default 10)")
    load.add_argument("--via", type=int, default=10, help="via-points per request (default 10)")
    load.add_argument("--points", type=int, default=100, help="query grid length (default 100)")
    load.add_argument("--method", default="mpgpr", choices=METHOD_NAMES, help="planner asked for (default mpgpr)")
    load.add_argument("--json", type=Path, help="write the figures as JSON here")
    load.set_defaults(func=run_load)


def run_latency(args) -> int:
    from robocell.bench.services import latency

    figures = latency(
        args.requests,
        tuple(args.clients),
        args.via,
        args.points,
        args.method,
        reply_encoding=args.reply_encoding,
        positions_only=args.positions_only,
        idle_requests=args.idle_requests,
        idle_gap_s=args.idle_gap,
        cpu_latency_us=args.cpu_latency_us,
    )
    print_latency(figures)
    write_json(args.json, figures)
    return 0


def run_steps(args) -> int:
    from robocell.bench.answer_steps import answer_steps

    figures = answer_steps(args.requests, args.via, args.points, args.method, args.reply_encoding)
    sizes = figures["reply_bytes"]
    print(
        f"one recovery answer, step by step: {args.points}-point grid, {args.via} via-points, {args.method}, "
        f"{figures['reply_encoding']} replies ({sizes[figures['reply_encoding']]} bytes), one client, "
        f"median ms of {args.requests}; load average {figures['load_average'][0]:.1f}"
    )
    service = figures["service_ms"]
    for step, ms in service.items():
        print(f"  service  {step:<40} {ms:>7.3f}")
    print(f"  service  {'sum of the steps':<40} {sum(service.values()):>7.3f}")
    for step, ms in figures["client_ms"].items():
        print(f"  client   {step:<40} {ms:>7.3f}")
    for name, ms in figures["transport_ms"].items():
        print(f"  transport: round trip of a bare {name} reply ({sizes[name]} bytes) {ms:.3f}")
    write_json(args.json, figures)
    return 0


def run_load(args) -> int:
    from robocell.bench.services import load

    figures = load(args.clients, args.seconds, args.via, args.points, args.method)
    again, rss = figures["second_run"], figures["rss_mb"]
    print(
        f"load: {args.clients} clients x {args.seconds:g} s, {args.method}, {args.via} via-points, "
        f"{args.points}-point grid"
    )
    for label, row in (("run 1", figures), ("run 2", again)):
        print(
            f"  {label}: {row['requests']} requests, {row['qps']:.0f} qps, p50 {row['p50_ms']:.2f} ms, "
            f"p99 {row['p99_ms']:.2f} ms, errors {row['errors']}"
        )
    print(f"  {'service':<12} {'RSS before MB':>14} {'after run 1':>12} {'after run 2':>12}")
    for name, before in rss["before"].items():
        print(f"  {name:<12} {before:>14.1f} {rss['after'][name]:>12.1f} {rss['after_second_run'][name]:>12.1f}")
    write_json(args.json, figures)
    return 0


def print_latency(figures: dict) -> None:
    print(
        f"RecoveryRequest over loopback Zenoh: {figures['n_points']}-point grid, {figures['n_via']} via-points, "
        f"{figures['method']}, {'positions only' if figures['positions_only'] else 'full poses'}, "
        f"{figures['reply_encoding']} replies; services and clients in separate processes on "
        f"{figures['cpu_count']} cores"
    )
    encoding = figures["reply_encoding"]
    kinds = (
        ("empty query", "empty_query"),
        (f"empty query, {figures['budget_ms']['idle_before_plan_ms']:g} ms apart", "empty_query_paced"),
        (f"plain get, {encoding}", "recovery"),
        ("plain get, json", "recovery_json"),
        (f"RobocellClient, {encoding}", "robocell_client"),
    )
    if figures.get("robocell_client_idle"):
        gap = f"{figures['idle_gap_s']:g} s apart"
        kinds += ((f"empty query, {gap}", "empty_query_idle"), (f"RobocellClient, {gap}", "robocell_client_idle"))
    held = figures.get("cpu_latency")
    sets = [("", figures)] + ([(f", {held['us']} us", held)] if held else [])
    width = max(len(what + suffix) for what, _kind in kinds for suffix, _measured in sets)
    header = (
        f"{'clients':>7} | {'what':<{width}} | {'p50 ms':>7} | {'p99 ms':>7} | {'qps':>7} | {'errors':>6} | "
        f"{'plan p50 ms':>11}"
    )
    print(header)
    print("-" * len(header))
    for n in figures["recovery"]:
        for suffix, measured in sets:
            for what, kind in kinds:
                if n not in measured[kind]:
                    continue
                row = measured[kind][n]
                plan = f"{row['server_plan_p50_ms']:>11.3f}" if "server_plan_p50_ms" in row else f"{'':>11}"
                codes = ", ".join(f"{code} {count}" for code, count in row.get("error_codes", {}).items())
                print(
                    f"{n:>7} | {what + suffix:<{width}} | {row['p50_ms']:>7.3f} | {row['p99_ms']:>7.3f} | "
                    f"{row['qps']:>7.0f} | {row['errors']:>6} | {plan}" + (f"  ({codes})" if codes else "")
                )
    if held:
        state = "held" if held["held"] else "NOT held (the warning above says why): the same conditions"
        print(f"rows ending in '{held['us']} us': the CPUs' wake-up latency limit {state}")
        before = held.get("limit_before_us")
        if before is not None and before <= held["us"]:
            print(f"  another process held a limit of {before} us throughout: the rows without it ran under it too")
        for n in figures["recovery"]:
            base, with_held = figures["recovery"][n], held["recovery"].get(n)
            if with_held and base["p50_ms"] > 0 and base["qps"] > 0:
                print(
                    f"  {n} client(s), plain get: p50 {with_held['p50_ms'] / base['p50_ms']:.2f}x, "
                    f"answers per second {with_held['qps'] / base['qps']:.2f}x with the limit held"
                )
    print(
        "plan p50 ms: time inside lfd.skill.plan on the service (RecoveryPath.compute_time_ms); the rest of a "
        "round trip is validation, encoding and Zenoh; the empty query is the same run's transport alone, back to "
        "back and with each client idle between queries as the services are between one client's requests"
    )
    print("CPU ms per answer, by process (router: the benchmark process, which runs the embedded router):")
    for n in figures["recovery"]:
        for suffix, measured in sets:
            for what, kind in kinds:
                cpu = measured[kind].get(n, {}).get("cpu_ms_per_answer")
                if cpu:
                    parts = ", ".join(f"{name} {ms:.3f}" for name, ms in cpu.items() if name != "total")
                    print(f"  {n} client(s), {what + suffix:<{width}}: total {cpu['total']:.3f} ({parts})")
    steps = figures["budget_ms"]
    print(
        f"budget of one answer ({steps['reply_bytes']:.0f}-byte JSON reply, {steps['reply_bytes_packed']:.0f} bytes "
        "packed), median ms in one process, BLAS 1 thread:"
    )
    for label, suffix in (("json", ""), ("packed", "_packed")):
        service = steps["request_decode"] + steps["plan"] + steps["reply_encode" + suffix]
        floats = f" (of which JSON floats {steps['reply_json_floats']:.3f})" if not suffix else ""
        print(
            f"  {label}: service: request decode {steps['request_decode']:.3f} + plan {steps['plan']:.3f} + reply "
            f"encode {steps['reply_encode' + suffix]:.3f} = {service:.3f}; client: reply decode "
            f"{steps['reply_decode' + suffix]:.3f}{floats}"
        )
    before = f"reply through the message's lists {steps['reply_encode_lists']:.3f}"
    if "orientation_uncached" in steps:
        before += f", learned orientations planned afresh {steps['orientation_uncached']:.3f}"
    print(f"  as before: {before}")
    print(
        f"  plan after the process slept {steps['idle_before_plan_ms']:g} ms (as the service between one client's "
        "requests): "
        f"{steps['plan_after_idle']:.3f} ms, {steps['plan_after_idle'] / steps['plan']:.2f}x the plan above"
    )
    labels = {
        "p50_ms_1_client": ("p50 from one client", "ms", "<="),
        "p99_ms_1_client": ("p99 from one client", "ms", "<="),
        "qps_4_clients": ("answers per second from four clients, no errors", "/s", ">="),
    }
    for suffix, measured in sets:
        for kind, rows in measured["targets"].items():
            what = dict((k, w) for w, k in kinds)[kind] + suffix
            for name, row in rows.items():
                label, unit, sign = labels[name]
                verdict = "met" if row["met"] else "NOT met"
                print(
                    f"target ({what}): {label} {sign} {row['target']:g} {unit}: {row['measured']:.3g} {unit}, {verdict}"
                )
