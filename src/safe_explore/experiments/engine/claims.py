"""Claims with measured verdicts: what each experiment checks, in one machine-readable form.

Every experiment states the claims it tests (the dissertation's, or this library's own
beyond it), each next to what the run measured and a verdict, in ``report.md`` (a table)
and in ``claims.json`` of its results folder (a list of :class:`Claim` records, written
atomically). ``safe-explore reproduce`` gathers the ``claims.json`` files of all
experiments into one table (:mod:`safe_explore.experiments.engine.reproduce`).

Verdicts are words, not booleans, because some claims are only partly measured:
:data:`HOLDS`, :data:`FAILS`, or a phrase starting with one of them (``"holds (3 of 4
variants)"``), or :data:`NOT_MEASURED` when the run lacks what the claim needs (e.g. the
unfiltered baseline was not run).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from safe_explore.io import atomic_write_json, read_json_file

__all__ = ["CLAIMS_FILE", "FAILS", "HOLDS", "NOT_MEASURED", "Claim", "claims_table",
           "normalise_verdict", "read_claims", "verdict", "write_claims"]

#: the file name of an experiment's claims in its results folder
CLAIMS_FILE = "claims.json"
HOLDS = "holds"
FAILS = "fails"
NOT_MEASURED = "not measured"
#: dissertation's claims and this library's own claims (beyond the dissertation)
SOURCES = ("dissertation", "project")


#: verdict words some reports use, and the verdict each one is
_SYNONYMS = {"reproduced": HOLDS, "not reproduced": FAILS, "no collision": HOLDS,
             "collides": FAILS, "not observed": f"{FAILS} (not observed)",
             "not seen in this run": f"{FAILS} (not seen in this run)",
             "not distinguished": f"{NOT_MEASURED} (not distinguished)"}


def normalise_verdict(text: str) -> str:
    """``text`` as a verdict starting with :data:`HOLDS`, :data:`FAILS` or
    :data:`NOT_MEASURED` (maps report words such as "reproduced" and "collides")."""
    t = str(text).strip()
    return _SYNONYMS.get(t.lower(), t)


def verdict(ok: bool | None, detail: str = "") -> str:
    """:data:`HOLDS` / :data:`FAILS` (``None``: :data:`NOT_MEASURED`), with an optional
    ``detail`` in parentheses."""
    word = NOT_MEASURED if ok is None else (HOLDS if ok else FAILS)
    return f"{word} ({detail})" if detail else word


@dataclass(frozen=True)
class Claim:
    """One claim an experiment tests.

    Args:
        claim: the statement, in words (e.g. "SHERPA: no fatal transition").
        measured: what this run measured, with its counts (e.g. "0 fatal in 400 episodes").
        verdict: :data:`HOLDS`, :data:`FAILS` or :data:`NOT_MEASURED`, optionally followed
            by a detail in parentheses (see :func:`verdict`).
        source: ``"dissertation"`` (a claim of the dissertation) or ``"project"`` (this
            library's own claim beyond it).
    """

    claim: str
    measured: str
    verdict: str
    source: str = "dissertation"

    def __post_init__(self) -> None:
        for name in ("claim", "measured", "verdict"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name).strip():
                raise ValueError(f"Claim.{name} must be a non-empty string, "
                                 f"got {getattr(self, name)!r}")
        if self.source not in SOURCES:
            raise ValueError(f"Claim.source must be one of {', '.join(SOURCES)}, "
                             f"got {self.source!r}")
        if not self.verdict.startswith((HOLDS, FAILS, NOT_MEASURED)):
            raise ValueError(f"Claim.verdict must start with {HOLDS!r}, {FAILS!r} or "
                             f"{NOT_MEASURED!r}, got {self.verdict!r}")

    @property
    def holds(self) -> bool | None:
        """True / False for a measured verdict; None when not measured."""
        if self.verdict.startswith(NOT_MEASURED):
            return None
        return self.verdict.startswith(HOLDS)

    @classmethod
    def from_mapping(cls, record: Mapping[str, Any]) -> Claim:
        """A claim from a dict with the keys ``claim``, ``measured``, ``verdict`` (and
        optionally ``source``); ValueError naming a missing key."""
        missing = [k for k in ("claim", "measured", "verdict") if k not in record]
        if missing:
            raise ValueError(f"claim record lacks {', '.join(missing)}: {dict(record)!r}")
        return cls(str(record["claim"]), str(record["measured"]),
                   normalise_verdict(record["verdict"]),
                   str(record.get("source", "dissertation")))


def _as_claims(claims: Iterable[Claim | Mapping[str, Any]]) -> list[Claim]:
    return [c if isinstance(c, Claim) else Claim.from_mapping(c) for c in claims]


def write_claims(out_dir: str | Path, experiment: str,
                 claims: Iterable[Claim | Mapping[str, Any]]) -> Path:
    """Write ``claims.json`` in ``out_dir`` (atomically): ``{"experiment": ...,
    "claims": [...]}``; returns its path."""
    records = [asdict(c) for c in _as_claims(claims)]
    return atomic_write_json(Path(out_dir) / CLAIMS_FILE,
                             {"experiment": experiment, "claims": records})


def read_claims(out_dir: str | Path) -> tuple[str, list[Claim]]:
    """``(experiment, claims)`` from ``out_dir/claims.json``; a
    :class:`~safe_explore.io.CorruptFileError` (a ``ValueError``) names a malformed file."""
    path = Path(out_dir) / CLAIMS_FILE
    data = read_json_file(path, what="claims file")
    if (not isinstance(data, dict) or not isinstance(data.get("experiment"), str)
            or not isinstance(data.get("claims"), list)):
        raise ValueError(f"claims file '{path}': expected {{'experiment': str, 'claims': "
                         f"list}}")
    try:
        return data["experiment"], _as_claims(data["claims"])
    except (TypeError, AttributeError, ValueError) as exc:
        raise ValueError(f"claims file '{path}': {exc}") from None


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def claims_table(claims: Sequence[Claim | Mapping[str, Any]],
                 experiment: str | None = None) -> str:
    """A Markdown table of ``claims`` (columns claim, source, measured, verdict; with an
    ``experiment`` column first when ``experiment`` is given: one name for all rows)."""
    cs = _as_claims(claims)
    head = (["experiment"] if experiment else []) + ["claim", "source", "measured", "verdict"]
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join(["---"] * len(head)) + " |"]
    for c in cs:
        cells = ([experiment] if experiment else []) + [c.claim, c.source, c.measured,
                                                        f"**{c.verdict}**"]
        lines.append("| " + " | ".join(_cell(x) for x in cells) + " |")
    return "\n".join(lines) + "\n"
