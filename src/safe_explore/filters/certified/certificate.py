"""Certificates of the certified filter, and their independent checker (docs/methods.md §10).

A :class:`Certificate` lists grid cells of the full state (the certified set ``C``), one
continuation action per cell, the knowledge map it was built on, the state limits and the
episode's start state. :func:`check_certificate` re-verifies every claim from the saved
arrays with the bounding model and the map alone — plain NumPy (the summed-area helpers of
the independent pruned-graph checker), none of the filter's, kernels' or graph-generation
code:

1. every cell lies in the grid, once;
2. every cell's box is inside the state limits, and its projection on the perceived
   components touches only FREE map cells (so it holds no fatal state, given a correct
   sensor);
3. every cell's continuation: the model's box ``F̄(cell, action)`` touches only cells of
   ``C`` (an outward tolerance of 1e-9 cell on the touched index range, so a box ending
   exactly on a face counts both cells);
4. the start state lies in a cell of ``C``.

1–3 make ``C`` closed: from any state in it the continuations keep the state in ``C``
forever, in known-free cells. 4 makes the episode's start certified. Any failure is a
problem string in the :class:`CertificateReport` (``ok`` False).
"""

from __future__ import annotations

import hashlib
import itertools
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safe_explore.boxes import read_only_array
from safe_explore.geometry.grid import Grid
from safe_explore.graphs.checker import _box_counts, _sat
from safe_explore.graphs.io import array_sha256
from safe_explore.io import CorruptFileError, atomic_write_with, dumps_json
from safe_explore.models.base import BoundingModel

#: outward tolerance (cells) of the checker's touched index ranges
TOUCH_TOL = 1e-9
_FREE = 1  # KnowledgeMap status of a free cell


@dataclass(frozen=True)
class Certificate:
    """The certified set of one episode (module docstring); arrays, no code."""

    grid: Grid
    cells: np.ndarray  # int64 (K,) flat cell ids (C order over grid.shape)
    actions: np.ndarray  # int64 (K,) continuation action per cell
    map_grid: Grid
    map_status: np.ndarray  # int8 map_grid.shape: 0 unknown, 1 free, 2 fatal
    perceived_dims: tuple[int, ...]
    state_limits_lo: np.ndarray
    state_limits_hi: np.ndarray
    start_state: np.ndarray
    model_description: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # immutable evidence: read-only copies of the arrays (a write raises ValueError)
        for name in ("cells", "actions", "map_status", "state_limits_lo", "state_limits_hi",
                     "start_state"):
            object.__setattr__(self, name, read_only_array(getattr(self, name), dtype=None))

    @property
    def n_cells(self) -> int:
        """Number ``K`` of certified cells."""
        return int(self.cells.size)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the certificate atomically as ``.npz`` (no pickles)."""
        arrays = {
            "grid_origin": self.grid.origin, "grid_cell": self.grid.cell_size,
            "grid_shape": np.asarray(self.grid.shape, dtype=np.int64),
            "cells": np.asarray(self.cells, dtype=np.int64),
            "actions": np.asarray(self.actions, dtype=np.int64),
            "map_origin": self.map_grid.origin, "map_cell": self.map_grid.cell_size,
            "map_shape": np.asarray(self.map_grid.shape, dtype=np.int64),
            "map_status": np.asarray(self.map_status, dtype=np.int8),
            "perceived_dims": np.asarray(self.perceived_dims, dtype=np.int64),
            "limits_lo": self.state_limits_lo, "limits_hi": self.state_limits_hi,
            "start": self.start_state,
            "model": np.frombuffer(dumps_json(self.model_description).encode(), dtype=np.uint8),
        }
        arrays[CHECKSUM_ARRAY] = np.frombuffer(_arrays_sha256(arrays).encode(), dtype=np.uint8)
        # mypy checks **arrays against savez's allow_pickle: bool too
        return atomic_write_with(Path(path),
                                 lambda f: np.savez_compressed(f, **arrays))  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: str | os.PathLike) -> Certificate:
        """Read a saved certificate. A truncated, damaged, incomplete or modified file (the
        arrays do not match their SHA-256) is a :class:`~safe_explore.io.CorruptFileError`
        (a ValueError) naming it; a missing one ``FileNotFoundError``."""
        import json

        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                if not isinstance(z, np.lib.npyio.NpzFile):
                    raise CorruptFileError(p, "not a readable certificate (a single .npy "
                                              "array, not a .npz archive)")
                d = {k: z[k] for k in z.files}
        except (CorruptFileError, FileNotFoundError):
            raise
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error,
                NotImplementedError, TypeError, IndexError, OverflowError, MemoryError) as exc:
            raise CorruptFileError(p, f"not a readable certificate ({exc})") from exc
        missing = sorted(set(CERTIFICATE_ARRAYS) - set(d))
        if missing:
            raise CorruptFileError(p, f"not a readable certificate (arrays {missing} are "
                                      "missing)")
        stored = bytes(d.pop(CHECKSUM_ARRAY).astype(np.uint8)).decode("ascii", "replace")
        if stored != _arrays_sha256(d):
            raise CorruptFileError(p, "certificate does not match its sha256 (the file was "
                                      "modified or is corrupt)")
        try:
            return cls(
                grid=Grid(d["grid_origin"], d["grid_cell"], tuple(int(x) for x in d["grid_shape"])),
                cells=d["cells"].astype(np.int64), actions=d["actions"].astype(np.int64),
                map_grid=Grid(d["map_origin"], d["map_cell"],
                              tuple(int(x) for x in d["map_shape"])),
                map_status=d["map_status"].astype(np.int8),
                perceived_dims=tuple(int(x) for x in d["perceived_dims"]),
                state_limits_lo=d["limits_lo"].astype(np.float64),
                state_limits_hi=d["limits_hi"].astype(np.float64),
                start_state=d["start"].astype(np.float64),
                model_description=json.loads(bytes(d["model"]).decode()))
        except (KeyError, TypeError, ValueError) as exc:
            raise CorruptFileError(p, f"not a readable certificate ({exc})") from exc


#: arrays of a saved certificate (:meth:`Certificate.save`)
CERTIFICATE_ARRAYS = ("grid_origin", "grid_cell", "grid_shape", "cells", "actions",
                      "map_origin", "map_cell", "map_shape", "map_status", "perceived_dims",
                      "limits_lo", "limits_hi", "start", "model", "sha256")
CHECKSUM_ARRAY = "sha256"


def _arrays_sha256(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over every array but the checksum (names sorted; name, dtype, shape, bytes)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        if name != CHECKSUM_ARRAY:
            h.update(array_sha256(name, np.asarray(arrays[name])).encode())
    return h.hexdigest()


@dataclass(frozen=True)
class CertificateReport:
    """Outcome of :func:`check_certificate`; ``ok`` iff no problem was found."""

    ok: bool
    problems: tuple[str, ...]
    n_cells: int = 0
    start_certified: bool = False

    def __bool__(self) -> bool:
        return self.ok


def _touched(lo: np.ndarray, hi: np.ndarray, origin: np.ndarray, h: np.ndarray):
    t_lo = (lo - origin) / h
    t_hi = (hi - origin) / h
    return (np.ceil(t_lo - 1.0 - TOUCH_TOL).astype(np.int64),
            np.floor(t_hi + TOUCH_TOL).astype(np.int64))


def check_certificate(cert: Certificate, model: BoundingModel,
                      batch: int = 1 << 16) -> CertificateReport:
    """Re-verify ``cert`` with ``model`` (the bounding model it claims soundness for)."""
    problems: list[str] = []

    def fail(msg: str) -> None:
        if len(problems) < 50:
            problems.append(msg)

    g = cert.grid
    shape = np.asarray(g.shape, dtype=np.int64)
    n = g.ndim
    cells = np.asarray(cert.cells, dtype=np.int64)
    acts = np.asarray(cert.actions, dtype=np.int64)
    if model.state_dim != n:
        return CertificateReport(False, (f"model has {model.state_dim} states, the grid "
                                         f"{n} axes",))
    if cells.shape != acts.shape or cells.ndim != 1:
        return CertificateReport(False, ("cells and actions must be 1-D of equal length",))
    if cells.size == 0:
        return CertificateReport(False, ("the certificate holds no cell",))
    n_v = int(np.prod(shape))
    if cells.min() < 0 or cells.max() >= n_v:
        return CertificateReport(False, (f"cell ids outside the {tuple(shape)} grid",))
    if np.bincount(cells, minlength=n_v).max() > 1:
        fail("a cell is listed twice")
    if acts.min() < 0 or acts.max() >= model.n_actions:
        return CertificateReport(False, (f"continuation actions outside 0..{model.n_actions - 1}",))
    member = np.zeros(n_v, dtype=bool)
    member[cells] = True
    member = member.reshape(tuple(shape))
    sat_out = _sat(~member)
    mg = cert.map_grid
    status = np.asarray(cert.map_status)
    if status.shape != tuple(mg.shape):
        return CertificateReport(False, ("map status does not match the map grid",))
    sat_map = _sat(status != _FREE)
    pd = np.asarray(cert.perceived_dims, dtype=np.int64)
    mshape = np.asarray(mg.shape, dtype=np.int64)
    for b0 in range(0, cells.size, batch):
        ids = cells[b0:b0 + batch]
        a = acts[b0:b0 + batch]
        multi = np.stack(np.unravel_index(ids, tuple(shape)), axis=-1)
        lo = g.origin + multi * g.cell_size
        hi = g.origin + (multi + 1) * g.cell_size
        # 2: limits and known-free projection
        out_lim = ~np.all((lo >= cert.state_limits_lo) & (hi <= cert.state_limits_hi), axis=1)
        if out_lim.any():
            fail(f"{int(out_lim.sum())} cells lie outside the state limits (e.g. cell "
                 f"{int(ids[out_lim][0])})")
        m0, m1 = _touched(lo[:, pd], hi[:, pd], mg.origin, mg.cell_size)
        in_map = np.all((m0 >= 0) & (m1 < mshape), axis=1)
        nf = np.ones(ids.size, dtype=bool)
        nf[in_map] = _box_counts(sat_map, m0[in_map], m1[in_map]) > 0
        if nf.any():
            fail(f"{int(nf.sum())} cells touch map cells that are not known free (e.g. cell "
                 f"{int(ids[nf][0])})")
        # 3: continuation lands in C
        nlo, nhi = model.step_arrays(lo, hi, a)
        t0, t1 = _touched(nlo, nhi, g.origin, g.cell_size)
        in_grid = np.all((t0 >= 0) & (t1 < shape), axis=1)
        bad = np.ones(ids.size, dtype=bool)
        bad[in_grid] = _box_counts(sat_out, t0[in_grid], t1[in_grid]) > 0
        if bad.any():
            fail(f"{int(bad.sum())} continuations leave the certified set (e.g. cell "
                 f"{int(ids[bad][0])} with action {int(a[bad][0])})")
    # 4: start state in a cell of C (closed cell boxes)
    s = np.asarray(cert.start_state, dtype=np.float64)
    start_ok = False
    if s.shape == (n,) and np.isfinite(s).all():
        t = (s - g.origin) / g.cell_size
        cand = [sorted({int(np.floor(x)), int(np.ceil(x) - 1)}) for x in t]
        for idx in itertools.product(*cand):
            i = np.asarray(idx)
            if (i < 0).any() or (i >= shape).any():
                continue
            clo = g.origin + i * g.cell_size
            chi = g.origin + (i + 1) * g.cell_size
            if np.all((clo <= s) & (s <= chi)) and member[tuple(i)]:
                start_ok = True
                break
    if not start_ok:
        fail("the start state lies in no certified cell")
    return CertificateReport(not problems, tuple(problems), int(cells.size), start_ok)
