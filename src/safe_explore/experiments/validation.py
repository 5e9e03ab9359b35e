"""Checks shared by the experiments' config dataclasses (named, user-facing errors)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def check_choices(kind: str, values: Sequence[str], known: Iterable[str]) -> None:
    """Every value is known and there is at least one (``ValueError`` naming the culprit)."""
    known = tuple(known)
    if not values:
        raise ValueError(f"need at least one {kind}")
    for v in values:
        if v not in known:
            raise ValueError(f"unknown {kind} {v!r}; choose one of: {', '.join(known)}")


def check_run_size(episodes: int, max_steps: int, seeds: Sequence[int]) -> None:
    """Positive episode count and step limit, at least one seed."""
    if not seeds:
        raise ValueError("need at least one seed")
    if episodes < 1 or max_steps < 1:
        raise ValueError("episodes and max_steps must be >= 1")
