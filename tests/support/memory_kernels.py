"""The memory's implementations, by name, for tests that must hold for each: its NumPy path,
and its compiled kernel with and without AVX2 (mapper_service/_memory_kernel.c)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from mapper_service import memory

KERNELS = ("numpy", "compiled", "compiled, no SIMD")


@contextmanager
def kernel(name: str) -> Iterator[bool]:
    """While it lasts, the implementation ``name`` is the one to build: yields ``compiled``
    for :class:`~mapper_service.memory.Memory` (a name this machine cannot run skips)."""
    if name == "numpy":
        yield False
        return
    if not memory.COMPILED:
        pytest.fail("the memory's compiled kernel is not built here: is a C compiler installed?")
    from mapper_service import _memory_kernel

    if name == "compiled":
        if not _memory_kernel.use_simd(True):
            pytest.skip("this processor has no AVX2: the compiled kernel runs its plain loop")
        yield True
        return
    _memory_kernel.use_simd(False)
    try:
        yield True
    finally:
        _memory_kernel.use_simd(True)
