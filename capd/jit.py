"""Compiled per-frame kernels: the one way capd compiles numerics with numba; no numerics of its own.

The live stages handle tens of markers per frame, where numpy's per-call overhead, not the
arithmetic, sets the cost. A kernel is a plain Python function over numpy arrays and scalars,
compiled on first call, run without the GIL (``nogil``: the pipeline's other threads go on while
a frame is computed) and cached on disk beside its module, or under ``NUMBA_CACHE_DIR`` where the
package folder is read-only (the systemd unit sets it); where no cache can be written at all it is
compiled anew in each process.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

Function = TypeVar("Function", bound=Callable[..., Any])


def kernel(function: Function) -> Function:
    """``function`` compiled by numba in nopython mode, keeping its signature for type checking."""
    try:
        compiled = numba.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # no writable cache location: compile per process instead
        compiled = numba.njit(cache=False, nogil=True)(function)
    return cast(Function, compiled)
