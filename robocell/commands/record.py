"""`robocell record --out FILE.mcap`: record matching Zenoh traffic to MCAP until stopped."""

from __future__ import annotations

import sys
import time

from robocell.commands.output import prepare_output
from robocell.commands.session import add_session_arguments, command_session
from robocell.lfd.errors import InputError


def register(sub) -> None:
    rec = sub.add_parser("record", help="record matching Zenoh traffic to MCAP until stopped")
    rec.add_argument("--out", required=True, help="output .mcap file")
    rec.add_argument("--key", default=None, help="key expression (default robocell/<cell>/**)")
    rec.add_argument(
        "--taps",
        action="store_true",
        help="record only the services' copies of what they received and answered (robocell/<cell>/tap/**): "
        "all the recorder identity may read under --secure",
    )
    rec.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    add_session_arguments(rec)
    rec.set_defaults(func=cmd_record)


def cmd_record(args) -> int:
    from robocell.services.recorder import Recorder
    from robocell.services.runtime import stop_on_signals
    from robocell.services.zenoh_session import Keys

    if args.duration is not None and not args.duration > 0:  # also NaN
        raise InputError(
            f"--duration must be a positive number of seconds, got {args.duration}",
            field="--duration",
            value=args.duration,
        )
    keys = Keys(args.cell)
    key = args.key or (keys.tap() if args.taps else keys.everything)
    with command_session(args) as session, stop_on_signals() as stop:
        try:
            recorder = Recorder(session, prepare_output(args.out), key, keys)  # its folder made, as --json's
        except OSError as exc:
            told = f"--out {args.out!r}: cannot write it: {exc.strerror}"
            raise InputError(told, field="--out", value=args.out) from None
        print(f"recording {key} to {args.out} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.wait(0.1):
            if deadline is not None and time.monotonic() >= deadline:
                break
        count = recorder.close()
    print(f"recorded {count} messages to {args.out}")
    return 0
