"""Build a safety filter by name from a task's :class:`~safe_explore.spec.SafetySpec`.

Each named filter has a frozen settings dataclass (:data:`FILTER_CONFIGS`); the settings
of a filter for a task are its dataclass defaults, overridden by the task's preset
(``spec.presets[name]``), overridden by the user's. Experiments hold one settings object
per filter in their config (see :func:`filter_settings`), so the CLI's ``--set
sherpa.horizon=30`` reaches them and the resolved values are saved with the results.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from typing import Any

from safe_explore.filters.base import NoFilter, SafetyFilter
from safe_explore.filters.baselines import (
    FixedBackupConfig,
    FixedBackupFilter,
    PenaltyConfig,
    PenaltyFilter,
)
from safe_explore.filters.catalogue import FILTER_CATALOGUE, UnguaranteedFilterWarning
from safe_explore.filters.certified.certified import CertifiedConfig, CertifiedFilter
from safe_explore.filters.certified.certified_hold_points import (
    HoldPointConfig,
    HoldPointFilter,
)
from safe_explore.filters.certified.certified_invariant import (
    InvariantSetConfig,
    InvariantSetFilter,
)
from safe_explore.filters.sherpa.optisherpa import OptiSherpa, OptiSherpaConfig
from safe_explore.filters.sherpa.sherpa import Sherpa, SherpaConfig
from safe_explore.filters.shields.vertex_class import VertexClassConfig, VertexClassFilter
from safe_explore.spec import SafetySpec

FILTER_NAMES = ("none", "penalty", "fixed-backup", "sherpa", "optisherpa", "certified",
                "certified-invariant", "certified-hold-points", "vertex-class")

#: the filter class behind each name (``supports_continuous``: takes a ``Box`` action space)
FILTER_CLASSES: dict[str, type[SafetyFilter]] = {
    "none": NoFilter, "penalty": PenaltyFilter, "fixed-backup": FixedBackupFilter,
    "sherpa": Sherpa, "optisherpa": OptiSherpa, "certified": CertifiedFilter,
    "certified-invariant": InvariantSetFilter, "certified-hold-points": HoldPointFilter,
    "vertex-class": VertexClassFilter,
}

#: filters that take a continuous action space (``SafetySpec.input_box``)
CONTINUOUS_FILTER_NAMES = tuple(n for n in FILTER_NAMES if FILTER_CLASSES[n].supports_continuous)

#: settings dataclass of each named filter that has settings
FILTER_CONFIGS: dict[str, type] = {
    "penalty": PenaltyConfig,
    "fixed-backup": FixedBackupConfig,
    "sherpa": SherpaConfig,
    "optisherpa": OptiSherpaConfig,
    "certified": CertifiedConfig,
    "certified-invariant": InvariantSetConfig,
    "certified-hold-points": HoldPointConfig,
    "vertex-class": VertexClassConfig,
}


def settings_field_name(filter_name: str) -> str:
    """Config field holding a filter's settings (``fixed-backup`` -> ``fixed_backup``)."""
    return filter_name.replace("-", "_")


def filter_settings(name: str, presets: Mapping[str, Mapping[str, Any]] | None = None,
                    **overrides: Any) -> Any:
    """Settings object of filter ``name``: defaults < ``presets[name]`` < ``overrides``.

    Unknown keys or bad values raise ``ValueError`` naming the filter and the key.
    """
    if name not in FILTER_CONFIGS:
        raise ValueError(f"filter {name!r} has no settings; filters with settings: "
                         f"{', '.join(FILTER_CONFIGS)}")
    cls = FILTER_CONFIGS[name]
    values = {**dict((presets or {}).get(name, {})), **overrides}
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown setting {unknown[0]!r} of filter {name!r}; its settings: "
                         f"{', '.join(sorted(known))}")
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"bad settings for filter {name!r}: {exc}") from exc


def make_filter(name: str, spec: SafetySpec, settings: Any = None,
                seed: int | None = None) -> SafetyFilter:
    """Filter ``name`` for ``spec``.

    ``settings``: the filter's settings object (see :data:`FILTER_CONFIGS`), a mapping of
    overrides of the task's preset, or None (the task's preset). ``seed`` seeds the
    filters that draw random candidates (SHERPA, OptiSHERPA).

    ``none``: pass-through; ``penalty``: pass-through with ``crash_penalty``;
    ``fixed-backup``: Hans et al. (2008) with the spec's ``backup_controller``;
    ``sherpa`` / ``optisherpa``: :class:`Sherpa` / :class:`OptiSherpa`; ``certified``:
    :class:`CertifiedFilter` (its guarantee needs no closeness premise);
    ``certified-invariant``: :class:`InvariantSetFilter` (the same guarantee for tasks with
    an a-priori hold law, ``spec.hold_law``: the F-16's linear plant and the planar
    quadrotor's continuous figure-8); ``certified-hold-points``: :class:`HoldPointFilter`
    (the same guarantee over a library of free hold points, for a continuous position-hold
    law whose hold axes are the perceived components, on a piecewise model: the continuous
    rotorpy room); ``vertex-class``:
    :class:`VertexClassFilter` (dissertation Ch. 6; it generates its graph over the state,
    seconds for 10^6 vertices).

    What each guarantees, and under which premise, is ``FILTER_CATALOGUE[name]``
    (:class:`~safe_explore.filters.catalogue.FilterCard`). A filter with no formal
    guarantee (``vertex-class``) built for a task it was never measured on raises an
    :class:`~safe_explore.filters.catalogue.UnguaranteedFilterWarning`.
    """
    if not isinstance(spec, SafetySpec):
        raise TypeError(f"make_filter needs a SafetySpec (env.unwrapped.safety_spec()), got "
                        f"{type(spec).__name__}")
    if name in FILTER_CLASSES and spec.continuous and not FILTER_CLASSES[name].supports_continuous:
        raise ValueError(f"filter {name!r} takes only a finite action set; the action space "
                         f"of {spec.name!r} is continuous (SafetySpec.input_box). Filters for "
                         f"continuous actions: {', '.join(CONTINUOUS_FILTER_NAMES)}")
    if name == "none":
        if settings:
            raise ValueError(f"filter 'none' takes no settings, got {settings!r}")
        return NoFilter.from_spec(spec)
    if name not in FILTER_CONFIGS:
        raise ValueError(f"unknown filter {name!r}; choose one of: {', '.join(FILTER_NAMES)}")
    cfg_cls = FILTER_CONFIGS[name]
    if settings is None or isinstance(settings, Mapping):
        cfg = filter_settings(name, spec.presets, **dict(settings or {}))
    elif isinstance(settings, cfg_cls):
        cfg = settings
    else:
        raise TypeError(f"settings of filter {name!r} must be a {cfg_cls.__name__} or a "
                        f"mapping, got {type(settings).__name__}")
    filt = _build(name, spec, cfg, seed)
    # warned once the filter builds: a filter the spec cannot carry raises instead
    advice = FILTER_CATALOGUE[name].warning(spec.name)
    if advice is not None:
        warnings.warn(advice, UnguaranteedFilterWarning, stacklevel=2)
    return filt


def _build(name: str, spec: SafetySpec, cfg: Any, seed: int | None) -> SafetyFilter:
    """The filter ``name`` (not ``none``) from its validated settings ``cfg``."""
    if name == "penalty":
        return PenaltyFilter.from_spec(spec, cfg)
    if name == "fixed-backup":
        return FixedBackupFilter(spec, cfg)
    if name == "sherpa":
        return Sherpa(spec, cfg, seed=seed)
    if name == "certified":
        return CertifiedFilter(spec, cfg, seed=seed)
    if name == "certified-invariant":
        return InvariantSetFilter(spec, cfg)
    if name == "certified-hold-points":
        return HoldPointFilter(spec, cfg)
    if name == "vertex-class":
        return VertexClassFilter(spec, cfg)
    return OptiSherpa(spec, cfg, seed=seed)
