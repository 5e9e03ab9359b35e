"""Numba kernels cached on disk (``cache=True``) take the interval arithmetic's constants
as arguments: Numba freezes a global into the compiled code and keys its cache on the
defining file only, so a constant read from another module would go stale after an edit
(issue 21, item 5). Here a temporary copy of the package compiles and caches the linear
model's kernel, then ``interval.REL_WIDEN`` is changed in the copy and the same cached
kernel must return the wider boxes."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import safe_explore

_SCRIPT = """
import numpy as np
from safe_explore.models.linear import LinearIntervalModel
eye = np.eye(2)
m = LinearIntervalModel(eye * 0.9, eye * 1.1, np.full((2, 1), 0.1), np.full((2, 1), 0.2),
                        np.zeros(2), np.full(2, 0.01), np.array([[-1.0], [1.0]]), 0.1)
lo, hi = m.step_arrays(np.full((1, 2), 1e6), np.full((1, 2), 1e6 + 1.0), np.array([1]))
print(repr(float(hi[0, 0] - lo[0, 0])))
"""


def _width(src: Path) -> float:
    out = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True,
                         env={"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin"},
                         timeout=600, check=True).stdout
    return float(out.strip().splitlines()[-1])


def test_a_changed_widening_constant_reaches_the_cached_kernel(tmp_path):
    pkg = Path(safe_explore.__file__).parent
    root = tmp_path / "src"
    shutil.copytree(pkg, root / "safe_explore",
                    ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    before = _width(root)  # compiles and caches the kernel in the copy
    assert _width(root) == before  # the cache hit gives the same number
    cached = list((root / "safe_explore" / "models" / "__pycache__").glob("linear.*.nbi"))
    assert cached, "the kernel was not cached on disk"
    interval = root / "safe_explore" / "interval.py"
    text = interval.read_text()
    assert "REL_WIDEN = 4.0 * EPS" in text
    interval.write_text(text.replace("REL_WIDEN = 4.0 * EPS", "REL_WIDEN = 4096.0 * EPS"))
    after = _width(root)  # linear.py is unchanged: its cache entry is still used
    assert after > before, (before, after)
