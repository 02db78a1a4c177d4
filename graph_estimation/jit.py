"""Compiled kernels for the filters' per-keyframe arithmetic (numba, ahead of the first call).

The filters' steps are a few dozen products of matrices of 3 to 27 rows. In numpy each
product costs a microsecond of call overhead, more than its arithmetic, and a keyframe makes
hundreds of them; the profile has no single hot spot left to tune. The kernels written with
:func:`kernel` do a whole step (a preintegration, a covariance step, a Joseph update) in one
call, in loops over floats that numba compiles to machine code.

- Each kernel is compiled on its first call and cached beside its module (``__pycache__``),
  so a fresh install pays about a second per kernel once, later processes load them in
  milliseconds. Where the package directory is read-only, numba caches under
  ``NUMBA_CACHE_DIR`` when set, and otherwise compiles in every process.
- ``NUMBA_DISABLE_JIT=1`` runs the same kernels as plain Python (slowly), for a debugger.
- Kernels take and return float64 arrays and floats only, and allocate their outputs (the
  filters rebind their arrays rather than write into them, see
  :class:`~graph_estimation.rigid_body_ekf.RigidBodyEkf`). Products are written as loops:
  numba's ``np.dot`` needs SciPy's BLAS, which the project does not depend on, and at these
  sizes loops are as fast.

Each kernel's docstring holds its equations; the tests check every kernel against the same
equations written with numpy.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import numba

__all__ = ["kernel"]

F = TypeVar("F", bound=Callable[..., object])


def kernel(function: F) -> F:
    """Compile ``function`` with numba in nopython mode, cached on disk (module docstring)."""
    return numba.njit(cache=True, nogil=True)(function)  # type: ignore[return-value]
