"""What each named filter guarantees, and what its task must provide for it.

One :class:`FilterCard` per name of :data:`~safe_explore.filters.factory.FILTER_NAMES`.
``guarantee`` is one of :data:`GUARANTEE_LEVELS`:

* ``"certified"``: with a sound bounding model (every true successor inside the model's
  box, on the declared parameter and disturbance bounds), no fatal transition and no
  ``stuck`` step from a certified start: the guarantee needs nothing else;
* ``"conditional"``: no fatal transition while the method's stated premise holds
  (SHERPA's closeness premise, the a-priori backup controller's invariance); when the
  premise fails the decision is ``stuck`` (counted, reported) and may crash;
* ``"measured"``: no formal guarantee; a zero-crash rate measured on the tasks in
  ``measured_on`` only. :func:`~safe_explore.filters.factory.make_filter` warns
  (:class:`UnguaranteedFilterWarning`) when such a filter is built for any other task;
* ``"none"``: no filtering at all (a baseline).

``needs`` lists the :class:`~safe_explore.spec.SafetySpec` fields the filter refuses to
build without (a :class:`~safe_explore.spec.SpecError` names the missing one;
``map_grid`` comes with ``perceived_dims`` and ``sensor_radius``).
"""

from __future__ import annotations

from dataclasses import dataclass

#: guarantee levels, strongest first
GUARANTEE_LEVELS = ("certified", "conditional", "measured", "none")


class UnguaranteedFilterWarning(UserWarning):
    """A filter with no formal guarantee was built for a task it was never measured on."""


@dataclass(frozen=True)
class FilterCard:
    """One filter's guarantee (a :data:`GUARANTEE_LEVELS` entry), its premise in words,
    the spec fields it needs, and the task ids (``SafetySpec.name``) a ``"measured"``
    filter's record comes from."""

    name: str
    guarantee: str
    premise: str
    needs: tuple[str, ...] = ()
    measured_on: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.guarantee not in GUARANTEE_LEVELS:
            raise ValueError(f"filter {self.name!r}: guarantee must be one of "
                             f"{GUARANTEE_LEVELS}, got {self.guarantee!r}")

    def warning(self, task: str) -> str | None:
        """The warning for building this filter for ``task`` (None: nothing to warn)."""
        if self.guarantee != "measured" or task in self.measured_on:
            return None
        where = ", ".join(self.measured_on) or "no task"
        return (f"filter {self.name!r} has no formal guarantee ({self.premise}); its "
                f"zero-crash record is measured on {where} only, not on {task!r}. For a "
                f"guarantee on your task use 'certified' (or 'sherpa' under its closeness "
                f"premise); silence this with warnings.filterwarnings('ignore', "
                f"category=UnguaranteedFilterWarning)")


_SOUND = "a sound bounding model of the plant on its declared bounds"

#: the card of every named filter, in :data:`~safe_explore.filters.factory.FILTER_NAMES`
#: order
FILTER_CATALOGUE: dict[str, FilterCard] = {card.name: card for card in (
    FilterCard("none", "none", "no filtering"),
    FilterCard("penalty", "none", "no filtering; a fatal transition's reward is penalised"),
    FilterCard("fixed-backup", "conditional",
               f"{_SOUND}, and an a-priori backup controller whose simulated boxes stay "
               f"known-safe from the states the agent reaches",
               needs=("map_grid", "backup_controller")),
    FilterCard("sherpa", "conditional",
               f"{_SOUND}, and the closeness premise: states within ε of a visited state "
               f"whose backup held are not lead-to-fatal",
               needs=("map_grid",)),
    FilterCard("optisherpa", "conditional",
               f"as sherpa ({_SOUND} and the closeness premise)",
               needs=("map_grid",)),
    FilterCard("certified", "certified", _SOUND, needs=("map_grid",)),
    FilterCard("certified-invariant", "certified",
               f"{_SOUND} and the spec's a-priori hold law (and its hold_model, when the spec "
               "declares one: an interval-linear model sound on the law's safe box for the "
               "law's own inputs)",
               needs=("hold_law",)),
    FilterCard("certified-hold-points", "certified",
               f"{_SOUND}, the spec's continuous position-hold law (hold axes = the perceived "
               "components) under its piecewise model; certified from a start in a usable "
               "P + E h (else stuck, reported)",
               needs=("hold_law", "map_grid")),
    FilterCard("vertex-class", "measured",
               "a one-step screen only: per-obstacle levels do not compose, beliefs about "
               "unseen parts are heuristics",
               needs=("map_grid",), measured_on=("safe_explore/ClutteredMAV-v0",
                                            "safe_explore/ClutteredMAVContinuous-v0")),
)}
