"""Command-line interface: ``safe-explore run EXPERIMENT [options]``.

A thin layer: it parses options into an experiment's config dataclass, calls the library
function, and prints where the report is. Errors in user input exit with status 2 and a
message naming the problem.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

EXPERIMENTS = ("quadrotor-sherpa",)


def _csv(value: str) -> tuple[str, ...]:
    items = tuple(v.strip() for v in value.split(",") if v.strip())
    if not items:
        raise argparse.ArgumentTypeError("expected a comma-separated list")
    return items


def _seeds(value: str) -> tuple[int, ...]:
    """``N`` means seeds ``0..N-1``; ``a,b,c`` lists them."""
    try:
        if "," in value:
            return tuple(int(v) for v in value.split(",") if v.strip())
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"seeds must be a count or a list, got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError("seed count must be >= 1")
    return tuple(range(n))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="safe-explore", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the experiments")
    run = sub.add_parser("run", help="run an experiment")
    run.add_argument("experiment", help=f"one of: {', '.join(EXPERIMENTS)}")
    run.add_argument("--agent", type=_csv, default=("qlearning",),
                     help="agents, comma-separated: qlearning, sarsa, random")
    run.add_argument("--filters", type=_csv, default=("none", "sherpa"),
                     help="filters, comma-separated: none, sherpa")
    run.add_argument("--episodes", type=int, default=200, help="episodes per job")
    run.add_argument("--seeds", type=_seeds, default=(0, 1), help="a count N or a list a,b,c")
    run.add_argument("--max-steps", type=int, default=400, help="episode step limit")
    run.add_argument("--out", required=True, help="results folder (resumed if it exists)")
    run.add_argument("--executor", default="process", help="process (default), serial or ray")
    run.add_argument("--workers", type=int, default=None, help="parallel jobs")
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.command == "list":
        print("\n".join(EXPERIMENTS))
        return 0
    if args.experiment not in EXPERIMENTS:
        parser.error(f"unknown experiment {args.experiment!r}; choose one of: "
                     f"{', '.join(EXPERIMENTS)}")
    from safe_explore.experiments.executor import JobError
    from safe_explore.experiments.quadrotor_sherpa import (
        QuadrotorSherpaConfig,
        run_quadrotor_sherpa,
    )

    try:
        cfg = QuadrotorSherpaConfig(agents=args.agent, filters=args.filters,
                                    episodes=args.episodes, seeds=args.seeds,
                                    max_steps=args.max_steps, executor=args.executor,
                                    workers=args.workers)
        rows = run_quadrotor_sherpa(cfg, args.out, progress=not args.no_progress)
    except (ValueError, ImportError) as exc:
        print(f"safe-explore: error: {exc}", file=sys.stderr)
        return 2
    except JobError as exc:
        print(f"safe-explore: a job failed: {exc}", file=sys.stderr)
        return 1
    for r in rows:
        print(f"{r['filter']:>8} {r['agent']:>10} seed {r['seed']}: "
              f"{r['fatal_transitions']} fatal, {r['goals_reached']}/{r['episodes']} goals")
    print(f"report: {args.out}/report.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
