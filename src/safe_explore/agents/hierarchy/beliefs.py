"""Belief sets: the possible projections of the fatal state space (docs/methods.md §8).

A belief is a mask over the cells of a projection's virtual space: True where the belief
says the cell is fatal (or not known to be free). A :class:`BeliefSet` is *exhaustive*
when it holds every mask the projection can produce, so every reading is matched exactly.

Matching a reading's mask ``m`` (True = not known free):

* **exact**: the belief equal to ``m`` (a dict look-up);
* **conservative**: a belief ``b ⊇ m`` (it calls fatal every cell the reading does not
  show free), the one with the fewest fatal cells; an action that belief deems safe is
  safe in reality, because it avoids a superset of the real fatal cells;
* **nearest**: the belief with the fewest disagreeing cells (not sound: it may call a
  fatal cell free; offered to measure what exhaustiveness buys).
"""

from __future__ import annotations

import numpy as np

MATCH_RULES = ("conservative", "nearest")


class BeliefSet:
    """A set of beliefs over a virtual space of ``n_cells`` cells.

    Args:
        masks: bool ``(n_beliefs, n_cells)``, True = fatal in that belief; distinct rows.
        name: how the set was made (for reports).
        exhaustive: whether the set holds every mask its projection can produce.
    """

    def __init__(self, masks: np.ndarray, name: str = "beliefs", exhaustive: bool = False
                 ) -> None:
        m = np.asarray(masks)
        if m.ndim != 2 or m.shape[0] < 1 or m.shape[1] < 1:
            raise ValueError(f"belief masks must be a non-empty 2-D array (n_beliefs, "
                             f"n_cells), got shape {m.shape}")
        if m.dtype != bool:
            if not np.isin(m, (0, 1)).all():
                raise ValueError("belief masks must be boolean (True = fatal cell)")
            m = m.astype(bool)
        m = m.copy()
        m.setflags(write=False)
        self.masks = m
        self.name = str(name)
        self.exhaustive = bool(exhaustive)
        self._lookup = {row.tobytes(): i for i, row in enumerate(m)}
        if len(self._lookup) != m.shape[0]:
            raise ValueError("belief masks must be distinct")

    def __len__(self) -> int:
        return int(self.masks.shape[0])

    @property
    def n_cells(self) -> int:
        """Number of cells of the virtual space (columns of ``masks``)."""
        return int(self.masks.shape[1])

    def check_fits(self, n_cells: int, what: str) -> None:
        """ValueError unless the beliefs are masks over ``n_cells`` cells (of ``what``)."""
        if self.n_cells != int(n_cells):
            raise ValueError(f"belief set {self.name!r} has masks over {self.n_cells} cells, "
                             f"but {what} has {n_cells}: the belief set does not match the "
                             f"projection")

    def _check_mask(self, mask) -> np.ndarray:
        m = np.asarray(mask, dtype=bool).reshape(-1)
        self.check_fits(m.size, "the reading")
        return m

    def match(self, mask) -> int:
        """Index of the belief equal to ``mask``, or -1."""
        return self._lookup.get(self._check_mask(mask).tobytes(), -1)

    def match_rule(self, mask, rule: str) -> int:
        """Index of the belief ``rule`` (see the module docstring) picks for ``mask``; -1 when
        no belief qualifies (conservative rule only)."""
        m = self._check_mask(mask)
        if rule == "conservative":
            ok = np.flatnonzero((self.masks | ~m).all(axis=1))
            if ok.size == 0:
                return -1
            return int(ok[np.argmin(self.masks[ok].sum(axis=1))])
        if rule == "nearest":
            return int(np.argmin((self.masks != m).sum(axis=1)))
        raise ValueError(f"unknown belief-matching rule {rule!r}; choose one of: "
                         f"{', '.join(MATCH_RULES)}")

    def subset(self, fraction: float, seed: int, keep: np.ndarray | None = None) -> BeliefSet:
        """A non-exhaustive set: a seeded random ``fraction`` of the beliefs, always holding
        those flagged in ``keep`` (bool ``(n_beliefs,)``)."""
        if not 0.0 < float(fraction) <= 1.0:
            raise ValueError(f"fraction must lie in (0, 1], got {fraction!r}")
        n = len(self)
        rng = np.random.default_rng(seed)
        chosen = np.zeros(n, dtype=bool)
        chosen[rng.permutation(n)[:max(1, int(round(fraction * n)))]] = True
        if keep is not None:
            chosen |= np.asarray(keep, dtype=bool)
        exhaustive = self.exhaustive and bool(chosen.all())
        return BeliefSet(self.masks[chosen], name=f"{self.name}[{fraction:g}, seed {seed}]",
                         exhaustive=exhaustive)


def exhaustive_cross_beliefs(projection) -> BeliefSet:
    """Every mask a :class:`~safe_explore.agents.hierarchy.projection.CrossProjection` can
    produce (one per projected state): the maze's exhaustive belief set."""
    return BeliefSet(projection.masks, name=f"cross-R{projection.sensor_range}-exhaustive",
                     exhaustive=True)
