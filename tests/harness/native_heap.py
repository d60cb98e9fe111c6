"""The C heap in use by this process, from glibc's ``mallinfo2`` (issue 25's soak).

Memory that C libraries allocate (protobuf's upb arenas, Zenoh, SQLite) is invisible to
``tracemalloc`` and too small against the whole RSS to see in a test: malloc's own count of the
bytes it handed out and got no ``free`` for is exact. glibc only (>= 2.33); elsewhere the tests
that need it are skipped.
"""

from __future__ import annotations

import ctypes
import ctypes.util

import pytest


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in (
            "arena",
            "ordblks",
            "smblks",
            "hblks",
            "hblkhd",
            "usmblks",
            "fsmblks",
            "uordblks",
            "fordblks",
            "keepcost",
        )
    ]


def _mallinfo2():
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    function = getattr(libc, "mallinfo2", None)
    if function is None:
        pytest.skip("needs glibc's mallinfo2 (glibc >= 2.33) to count the C heap")
    function.restype = _MallInfo2
    return function


def c_heap_in_use() -> int:
    """Bytes malloc handed out and that are not freed yet (heap and mmap'd blocks)."""
    info = _mallinfo2()()
    return int(info.uordblks + info.hblkhd)
