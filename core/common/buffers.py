"""Arrays that a loop fills once, row after row: a long simulation's trajectory and its sensitivities.

A 100,000-sample RTRL pass of the reentry vehicle (16 sensitivities) writes ~90 MB of
sensitivities, every byte once, in order. Memory that large is fresh from the kernel at every
call (the C library maps blocks over 32 MiB on their own and unmaps them when freed), and NumPy
advises the kernel to back every allocation from 4 MiB on with transparent huge pages
(``madvise(MADV_HUGEPAGE)``, numpy/_core/src/multiarray/alloc.c). A 2 MiB page fresh from
the kernel cost 2-4 ms of system time here (a 2-core virtual machine, THP ``madvise`` mode; no
compaction: ``compact_stall`` stayed 0 while ``thp_fault_alloc`` counted the pages), likely
memory the hypervisor had not backed yet: 1-2 µs per sample of the pass, a fifth of its cost,
in every pass that does not get the previous pass's freed huge pages back (a process's first
passes, or whenever another process took them). Ordinary 4 KiB pages come back from recently
freed memory: 0.2-0.5 µs per sample. A write-once stream gains next to nothing from huge pages
(~4 % of the pass when they are recycled, against up to 25 % when they are not), so
:func:`output_array` withdraws the advice (``MADV_NOHUGEPAGE``) before the array is touched,
and a pass's cost no longer depends on what the kernel has at hand
(``benchmarks/bench_scaling.py``).

The array is NumPy's own allocation (tracemalloc counts it, it is freed as any array is); only
the kernel's paging of it changes. Elsewhere than Linux, or without ``madvise``, it is
``np.empty``.
"""

from __future__ import annotations

import mmap
import sys

import numpy as np

#: NumPy's threshold for the huge-page advice (bytes); smaller arrays are left alone
HUGE_PAGE_ADVICE_BYTES = 1 << 22
_MADV_NOHUGEPAGE = getattr(mmap, "MADV_NOHUGEPAGE", 15)
_MADVISE: list = []  # [the libc function or None], looked up on first use


def _madvise():
    if not _MADVISE:
        fn = None
        if sys.platform.startswith("linux"):
            try:
                import ctypes

                fn = ctypes.CDLL(None, use_errno=True).madvise
                fn.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
                fn.restype = ctypes.c_int
            except (OSError, AttributeError):
                fn = None
        _MADVISE.append(fn)
    return _MADVISE[0]


def output_array(shape: tuple[int, ...]) -> np.ndarray:
    """An uninitialised C-contiguous float64 array of ``shape`` for a loop to fill, in ordinary
    (not huge) pages when it is at least :data:`HUGE_PAGE_ADVICE_BYTES` long.

    The advice covers the whole pages inside the array (the partial first and last pages may
    share their page with other data and keep theirs). A failing ``madvise`` changes nothing but
    the paging, so it is ignored.
    """
    a = np.empty(shape)
    if a.nbytes >= HUGE_PAGE_ADVICE_BYTES:
        fn = _madvise()
        if fn is not None:
            page = mmap.PAGESIZE
            start = -(-a.ctypes.data // page) * page
            end = (a.ctypes.data + a.nbytes) // page * page
            if end > start:
                fn(start, end - start, _MADV_NOHUGEPAGE)
    return a
