"""numba.njit with an on-disk cache when one can be written.

numba raises at decoration (that is, at import) when neither the source's __pycache__ nor its user-wide cache
directory is writable, as in a read-only install: then the kernels are compiled in every process instead.
"""

from __future__ import annotations

import warnings

import numba

_warned = False


def njit(**options):
    """``numba.njit(cache=True, **options)``, falling back to an uncached compile (with one warning)."""

    def decorate(func):
        global _warned
        try:
            return numba.njit(cache=True, **options)(func)
        except RuntimeError as error:  # "cannot cache function ...: no locator available"
            if not _warned:
                warnings.warn(
                    f"failsafe: numba cannot cache its compiled kernels ({error}); compiling them in "
                    f"this process (set NUMBA_CACHE_DIR to a writable directory)",
                    RuntimeWarning,
                    stacklevel=2,
                )
                _warned = True
            return numba.njit(**options)(func)

    return decorate
