"""`robocell train SKILL`: train a new model version of a skill from its stored demonstrations."""

from __future__ import annotations

import sys

from robocell.commands.session import add_session_arguments, command_session


def register(sub) -> None:
    from robocell.schemas import TrainRequest
    from robocell.services.client import TRAIN_TIMEOUT_S

    train = sub.add_parser("train", help="train a new model version of a skill from its stored demonstrations")
    train.add_argument("skill", help="skill to train")
    defaults = {name: field.default for name, field in TrainRequest.model_fields.items()}  # one place: the schema
    train.add_argument(
        "--components",
        type=int,
        default=defaults["n_components"],
        help=f"GMM components K (default {defaults['n_components']})",
    )
    train.add_argument(
        "--kernel",
        action="append",
        default=None,
        help="kernel name (se, matern12/32/52, matern:<nu>); once for every component, or repeated once per "
        f"component (--kernel se --kernel matern52 ...; default {defaults['kernels']})",
    )
    train.add_argument("--duration", type=float, default=None, help="aligned duration in s (default: reference demo)")
    train.add_argument(
        "--n-points",
        type=int,
        default=defaults["n_points"],
        help=f"alignment grid length (default {defaults['n_points']})",
    )
    train.add_argument("--no-fit", action="store_true", help="skip the hyperparameter fit")
    train.add_argument(
        "--no-orientation", action="store_true", help="positions only, even when demos have orientations"
    )
    train.add_argument(
        "--seed",
        type=int,
        default=defaults["seed"],
        help=f"seed of the GMM initialisation (default {defaults['seed']})",
    )
    train.add_argument(
        "--timeout",
        type=float,
        default=TRAIN_TIMEOUT_S,
        help=f"seconds to wait for the learner (default {TRAIN_TIMEOUT_S:g})",
    )
    add_session_arguments(train)
    train.set_defaults(func=cmd_train)


def cmd_train(args) -> int:
    from robocell.schemas import TrainRequest
    from robocell.services.client import RobocellClient

    data = {
        "skill": args.skill,
        "n_components": args.components,
        "duration": args.duration,
        "n_points": args.n_points,
        "fit_hyperparameters": not args.no_fit,
        "seed": args.seed,
        "orientation": not args.no_orientation,
    }
    if args.kernel:  # else the request's default kernel
        data["kernels"] = args.kernel[0] if len(args.kernel) == 1 else args.kernel
    request = TrainRequest.from_data(data)
    with command_session(args) as session:
        print(f"training {args.skill}...", file=sys.stderr, flush=True)
        reply = RobocellClient(session, args.cell).train(request, timeout=args.timeout)
    print(
        f"{reply.skill} version {reply.version}: {len(reply.demo_ids)} demos, K={reply.n_components}, "
        f"kernels {','.join(reply.kernels)}, time range {reply.time_range[0]:g}..{reply.time_range[1]:g} s, "
        f"trained in {reply.train_time_s:.2f} s"
    )
    return 0
