"""numba's compile cache, and the numpy paths where there is nowhere to keep it.

numba keeps compiled kernels next to their sources (``__pycache__``), in
``NUMBA_CACHE_DIR``, or in the user's cache folder, and needs that folder writable even to
read from it. An installation that the service's user may not write to (a root-owned
site-packages, a read-only container without ``NUMBA_CACHE_DIR``) would make every
``@njit(cache=True)`` raise at import. So :func:`njit` asks for the cache; where numba
finds no writable place at all it sets :data:`CACHED` to False, and the search takes its
numpy paths (the same answers, the speed from before the kernels): compiling every kernel
in every process would cost a minute of a 2-core machine before the service could answer.
The Docker image sets ``NUMBA_CACHE_DIR`` to a folder it fills when it is built.
"""

from __future__ import annotations

from collections.abc import Callable

import numba

CACHED = True
"""False once numba found no writable place for a kernel's cache: the callers then take
their numpy paths (the same answers) rather than compile in every process."""


def njit(**options) -> Callable:
    """``numba.njit(cache=True, **options)``, or without the cache where numba finds no
    writable place for it (and then :data:`CACHED` is False)."""

    def wrap(fn: Callable) -> Callable:
        global CACHED
        try:
            return numba.njit(cache=True, **options)(fn)
        except RuntimeError:  # "cannot cache function ...: no locator available"
            CACHED = False
            return numba.njit(cache=False, **options)(fn)

    return wrap
