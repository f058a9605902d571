"""numba's on-disk cache, told which other files a cached kernel compiles in.

numba stamps a cached kernel with its own source file only (numba 0.68: a
SHA-256 of its contents), so a kernel that calls kernels of another module
would go on running their old machine code from the cache after that module is
edited. `depends_on` adds the stamps of the called kernels (theirs extended the
same way, so it is transitive), and an edit to any of those files recompiles
the kernel.
"""

from __future__ import annotations

import hashlib
import inspect
from pathlib import Path


def _stamp_holder(kernel):
    """The object holding a cached kernel's source stamp (numba 0.68's `IndexDataCacheFile`), or None."""
    holder = getattr(getattr(kernel, "_cache", None), "_cache_file", None)
    return holder if hasattr(holder, "_source_stamp") else None


def _stamp(kernel):
    holder = _stamp_holder(kernel)
    if holder is not None:
        return holder._source_stamp
    source = inspect.getsourcefile(getattr(kernel, "py_func", kernel))  # a kernel without a cache
    return hashlib.sha256(Path(source).read_bytes()).digest()


def depends_on(*kernels):
    """Decorator, above `@numba.njit(cache=True)`: the cached kernel also goes stale when `kernels` do."""

    def extend(kernel):
        if not hasattr(kernel, "py_func"):  # NUMBA_DISABLE_JIT: a plain function, nothing cached
            return kernel
        holder = _stamp_holder(kernel)
        if holder is None:
            raise TypeError(f"{kernel!r} is not a numba kernel compiled with cache=True (or numba's cache changed)")
        holder._source_stamp = (holder._source_stamp, *(_stamp(k) for k in kernels))
        return kernel

    return extend
