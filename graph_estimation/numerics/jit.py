"""Compiled kernels for the filters' per-keyframe arithmetic (numba, ahead of the first call).

The filters' steps are a few dozen products of matrices of 3 to 27 rows. In numpy each
product costs a microsecond of call overhead, more than its arithmetic, and a keyframe makes
hundreds of them; the profile has no single hot spot left to tune. The kernels written with
:func:`kernel` do a whole step (a preintegration, a covariance step, a Joseph update) in one
call, in loops over floats that numba compiles to machine code.

- Each kernel is compiled on its first call and cached beside its module (``__pycache__``):
  a fresh clone pays tens of seconds for all of them once, later processes load them in
  well under a second. Where the package directory is
  read-only, numba caches under ``NUMBA_CACHE_DIR`` when set, else under the user's
  ``~/.cache/numba``. :func:`~graph_estimation.cascades.registry.run_estimator` runs each
  estimator over the log's first second before the timed run, so that its reported speed
  is the estimator's, not the loading's. The cache keeps the entries of edited kernels
  (it is keyed by source position); deleting ``__pycache__`` clears it.
- ``NUMBA_DISABLE_JIT=1`` runs the same kernels as plain Python (slowly, same results),
  for a debugger.
- Kernels take floats, ints, bools and C-ordered arrays (a different layout compiles a
  second version, so callers pass ``np.ascontiguousarray`` where an array may be a view),
  and allocate their outputs (the filters rebind their arrays rather than write into them,
  see :class:`~graph_estimation.ekf.rigid_body_ekf.RigidBodyEkf`). The per-sample IMU filters
  are the exception: each keeps its state in a private array that its step updates in
  place, and a block of samples runs the same step in a loop (e.g.
  :class:`~graph_estimation.frontend.contacts.GyroDifferentiator`), so the batch smoother's block
  and an online sample share one implementation. A single sample costs one compiled call.
  numba does not check indices: the Python side checks shapes where a caller could get
  them wrong (:func:`~graph_estimation.log.measurements.imu_vector`). Products are
  written as loops: numba's ``np.dot`` needs SciPy's BLAS, which the project does not
  depend on, and at these sizes loops are as fast. Slice arithmetic (``a[:3] += b``) is
  avoided too: numba compiles an array expression's broadcasting machinery, seconds of
  compile time for a few additions.

Each kernel's docstring holds its equations, and tests check the kernels against
independent references (the same equations in numpy, GTSAM, finite differences, or a batch
solution).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numba

__all__ = ["kernel", "cache_is_cold"]

F = TypeVar("F", bound=Callable[..., object])


def kernel(function: F) -> F:
    """Compile ``function`` with numba in nopython mode, cached on disk (module docstring)."""
    return numba.njit(cache=True, nogil=True)(function)  # type: ignore[return-value]


def cache_is_cold(package: Path | None = None) -> bool:
    """Whether no kernel is cached beside the package yet (the first run will compile them).

    Looks for numba's index files in the ``__pycache__`` folders of ``package`` (default:
    this one); False when the cache is elsewhere (``NUMBA_CACHE_DIR``, or a package folder
    numba cannot write to, whose kernels go to the user's cache: not looked into).
    """
    folder = package if package is not None else Path(__file__).resolve().parents[1]
    if os.environ.get("NUMBA_CACHE_DIR") or not os.access(folder, os.W_OK):
        return False
    return not any(folder.glob("**/__pycache__/*.nbi"))
