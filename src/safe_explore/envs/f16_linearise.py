"""Linear longitudinal F-16 model from JSBSim: trim, linearise, store, load (docs/methods.md §0).

Provenance of ``safe_explore/data/f16_linear_502fps.json`` (regenerate with
``python -m safe_explore.envs.f16_linearise``):

1. JSBSim (PyPI ``jsbsim`` 1.3.x), aircraft ``f16`` patched as described in
   :mod:`safe_explore.envs.f16_jsbsim` (FBW pitch loop bypassed, full elevator travel);
2. longitudinal trim (``FGFDMExec.do_trim(0)``) in level flight at 502 ft/s true airspeed,
   sea level (standard atmosphere), gear up, fuel frozen;
3. JSBSim's own numerical linearisation ``jsbsim.FGLinearization`` at that trim (central
   finite differences of the state derivatives over its 12 rigid-body states);
4. the longitudinal block ``(V, α, θ, q, h)`` of its system matrix and the elevator column
   of its input matrix, rescaled from the normalised command to radians of surface
   deflection (one unit = 25°, patch 3 of the plant).

The stored 12-state matrices show that the longitudinal/lateral coupling terms are below
1e-3 of the diagonal ones; the lateral states are dropped. Eigenvalues of the 4-state
block ``(V, α, θ, q)`` are stored next to the Stevens & Lewis reference values and a CG
sweep (see ``docs/f16.md``).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from safe_explore.envs.f16_jsbsim import (
    ELEVATOR_TRAVEL_DEG,
    cg_shift_for,
    import_jsbsim,
    jsbsim_version,
    make_fdm,
    trim_fdm,
)

DATA_FILE = "f16_linear_502fps.json"
#: CG of the task (fraction of c̄): where the 4-state modes match Stevens & Lewis'
TASK_XCG = 0.30
#: the 4-state model's modes quoted for Stevens & Lewis' F-16 at 502 ft/s, sea level
STEVENS_LEWIS_EIGS = {"short_period": (-1.20, 1.49), "phugoid": (-0.0087, 0.074)}
LONG_STATES = ("V", "alpha", "theta", "q", "h")
LONG_UNITS = ("ft/s", "rad", "rad", "rad/s", "ft")
_JSBSIM_NAMES = ("Vt", "Alpha", "Theta", "Q", "Alt")


def longitudinal_modes(A4: np.ndarray) -> dict[str, tuple[float, float]]:
    """Short-period and phugoid eigenvalues ``(re, im ≥ 0)`` of a 4x4 ``(V, α, θ, q)`` block.

    Complex pairs are sorted by modulus: the larger is the short period. Real roots (an
    unstable CG) are reported as ``(λ, 0)`` pairs, largest modulus first.
    """
    ev = sorted(np.linalg.eigvals(np.asarray(A4, dtype=float)), key=lambda z: -abs(z))
    up = [complex(z) for z in ev if z.imag >= 0]
    if len(up) == 2 and all(z.imag > 0 for z in up):
        return {"short_period": (up[0].real, up[0].imag), "phugoid": (up[1].real, up[1].imag)}
    return {f"mode_{i}": (complex(z).real, complex(z).imag) for i, z in enumerate(ev)}


def _linearise_fdm(fdm: Any) -> dict[str, Any]:
    jsbsim = import_jsbsim()
    lin = jsbsim.FGLinearization(fdm)
    names = list(lin.x_names)
    A_full = np.array(lin.system_matrix, dtype=float)
    B_full = np.array(lin.input_matrix, dtype=float)
    idx = [names.index(n) for n in _JSBSIM_NAMES]
    de = list(lin.u_names).index("DeCmd")
    per_rad = 1.0 / math.radians(ELEVATOR_TRAVEL_DEG)
    A = A_full[np.ix_(idx, idx)]
    B = B_full[idx, de] * per_rad
    return {"A": A, "B": B, "A_full": A_full, "B_full": B_full, "x_names": names,
            "x_units": list(lin.x_units), "u_names": list(lin.u_names)}


def linearise_jsbsim(speed_fps: float = 502.0, altitude_ft: float = 0.0,
                     xcg: float | None = TASK_XCG) -> dict[str, Any]:
    """Trim JSBSim's F-16 and linearise it; returns the JSON-ready record.

    ``A`` ``(5, 5)`` and ``B`` ``(5,)`` act on deviations of ``(V ft/s, α rad, θ rad,
    q rad/s, h ft)`` from trim and the elevator deviation in rad (positive trailing edge
    down). ``xcg``: CG in fractions of c̄ (``None``: JSBSim's shipped CG).
    """
    shift = cg_shift_for(xcg)
    fdm = make_fdm(shift)
    trim = trim_fdm(fdm, speed_fps, altitude_ft, shift)
    lin = _linearise_fdm(fdm)
    tr: dict[str, Any] = trim.as_dict()
    tr["xcg_target"] = xcg
    return {"trim": tr, "A": lin["A"].tolist(), "B": lin["B"].tolist(),
            "modes": longitudinal_modes(lin["A"][:4, :4]), "full": {
                "x_names": lin["x_names"], "x_units": lin["x_units"],
                "u_names": lin["u_names"], "A": lin["A_full"].tolist(),
                "B": lin["B_full"].tolist(), "u_units": "normalised commands"}}


def cg_sweep(xcg_fractions: tuple[float | None, ...] = (None, 0.30, 0.35),
             speed_fps: float = 502.0) -> list[dict[str, Any]]:
    """Trim and modes at other CG positions (``None``: JSBSim's shipped CG)."""
    out = []
    for x in xcg_fractions:
        rec = linearise_jsbsim(speed_fps, 0.0, xcg=x)
        out.append({"xcg_target": x, "xcg_fraction": rec["trim"]["xcg_fraction"],
                    "alpha_deg": rec["trim"]["alpha_deg"],
                    "elevator_deg": rec["trim"]["elevator_deg"], "modes": rec["modes"]})
    return out


def build_record(speed_fps: float = 502.0, altitude_ft: float = 0.0,
                 xcg: float | None = TASK_XCG) -> dict[str, Any]:
    """The complete data file: model, trim, provenance, eigenvalue cross-check."""
    rec = linearise_jsbsim(speed_fps, altitude_ft, xcg)
    rec = {
        "description": "Longitudinal F-16 linearised at trim by JSBSim; deviations from trim.",
        "states": list(LONG_STATES), "units": list(LONG_UNITS),
        "input": "elevator deflection deviation (rad, trailing edge down positive)",
        **rec,
        "provenance": {
            "tool": "JSBSim (PyPI jsbsim)", "version": jsbsim_version(),
            "aircraft": "aircraft/f16 (General Dynamics F-16A), patched copy: FBW pitch loop "
                        "bypassed (fcs/fbw-override=1), stick clip [-1,0.44] -> [-1,1], "
                        "elevator scale +-0.436 rad -> +-25 deg; empty-weight CG moved to put "
                        f"the CG at {xcg} cbar (AERORP = 0.35 cbar); fuel frozen; gear up",
            "trim": f"FGFDMExec.do_trim(0) (longitudinal), level flight, {speed_fps} ft/s true "
                    f"airspeed, {altitude_ft} ft (standard atmosphere)",
            "method": "jsbsim.FGLinearization (JSBSim's numerical linearisation); "
                      "longitudinal block (Vt, Alpha, Theta, Q, Alt); DeCmd column divided by "
                      "25 deg in rad",
            "generated_by": "safe_explore.envs.f16_linearise.build_record",
            "date": _dt.date.today().isoformat(),
        },
        "cross_check": {
            "stevens_lewis": {k: list(v) for k, v in STEVENS_LEWIS_EIGS.items()},
            "cg_sweep": cg_sweep(speed_fps=speed_fps),
        },
    }
    return rec


def default_data_path() -> Path:
    """Path of the packaged linear F-16 model (``safe_explore/data/``)."""
    return Path(str(resources.files("safe_explore").joinpath("data", DATA_FILE)))


def write_linear_data(path: str | Path | None = None) -> Path:
    """Regenerate the data file (atomically)."""
    from safe_explore.io import atomic_write_json, with_checksum

    out = Path(path) if path is not None else default_data_path()
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out, with_checksum(build_record()))
    return out


@lru_cache(maxsize=4)
def _load(path: str, mtime_ns: int) -> dict[str, Any]:
    from safe_explore.io import read_json_file

    return read_json_file(path, "linear F-16 data file", checksum=True)


def load_linear_data(path: str | Path | None = None) -> dict[str, Any]:
    """The stored record (cached; do not mutate). ``A``, ``B`` are returned as arrays.

    The file is validated (:class:`~safe_explore.io.CorruptFileError` naming it): complete
    JSON, its SHA-256 checksum, ``A`` 5x5 and ``B`` of length 5, finite.
    """
    from safe_explore.io import CorruptFileError

    p = Path(path) if path is not None else default_data_path()
    if not p.is_file():
        raise FileNotFoundError(f"linear F-16 data file {p} is missing; regenerate it with "
                                "`python -m safe_explore.envs.f16_linearise`")
    rec = dict(_load(str(p), p.stat().st_mtime_ns))
    try:
        A = np.asarray(rec["A"], dtype=float)
        B = np.asarray(rec["B"], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise CorruptFileError(p, f"linear F-16 data file lacks numeric A and B ({exc})"
                               ) from None
    if A.shape != (5, 5) or B.shape != (5,):
        raise CorruptFileError(p, f"A must be 5x5 and B of length 5, got {A.shape}, "
                                  f"{B.shape}")
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        raise CorruptFileError(p, "A and B must be finite")
    rec["A"], rec["B"] = A, B
    return rec


def main(argv: list[str] | None = None) -> int:
    """Command line: regenerate the linear F-16 model from JSBSim and write it (``--out``,
    default the package data file); returns the exit status."""
    ap = argparse.ArgumentParser(description="Regenerate the linear F-16 model from JSBSim.")
    ap.add_argument("--out", default=None, help=f"output JSON (default: package data/{DATA_FILE})")
    args = ap.parse_args(argv)
    out = write_linear_data(args.out)
    rec = load_linear_data(out)
    print(f"wrote {out}")  # CLI output, not library code
    for k, v in rec["modes"].items():
        print(f"  {k}: {v[0]:+.4f} ± {v[1]:.4f}j")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
