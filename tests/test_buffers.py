"""core.common.buffers: a loop's output arrays in ordinary pages (issue 14, the long recordings)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from semidae.core.common.buffers import HUGE_PAGE_ADVICE_BYTES, output_array


def _vm_flags(address: int) -> list[str]:
    """The kernel's VmFlags of the mapping holding ``address`` (/proc/self/smaps)."""
    flags, inside = None, False
    for line in Path("/proc/self/smaps").read_text().splitlines():
        head = line.split()[0]
        if "-" in head and not head.endswith(":"):
            lo, hi = (int(x, 16) for x in head.split("-"))
            inside = lo <= address < hi
        elif inside and line.startswith("VmFlags:"):
            flags = line.split()[1:]
    assert flags is not None, f"no mapping holds {address:#x}"
    return flags


def test_output_array_is_a_plain_writable_float_array():
    for shape in ((3, 5, 2), (2, 100_001, 6, 16)):
        a = output_array(shape)
        assert a.shape == shape and a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
        a[...] = 1.5  # every page is usable
        assert float(a.sum()) == 1.5 * a.size


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="madvise and /proc/self/smaps are Linux's")
def test_large_arrays_are_not_advised_into_huge_pages():
    """NumPy advises huge pages (VmFlags ``hg``) from 4 MiB on; the loop's large outputs carry the
    opposite advice (``nh``) on their whole pages, before they are touched."""
    large = output_array((1, 100_001, 6, 16))
    assert large.nbytes >= HUGE_PAGE_ADVICE_BYTES
    middle = large.ctypes.data + large.nbytes // 2
    flags = _vm_flags(middle)
    assert "nh" in flags and "hg" not in flags, flags
    plain = np.empty((1, 100_001, 6, 16))  # NumPy's own, for contrast: not withdrawn
    assert "nh" not in _vm_flags(plain.ctypes.data + plain.nbytes // 2)
