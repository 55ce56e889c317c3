"""``core.allocator``: glibc keeps freed memory mapped for the next step or frame."""

from __future__ import annotations

import platform

import pytest

import fastervoxelpose.allocator as old_path
from fastervoxelpose.core import allocator
from fastervoxelpose.core.allocator import keep_freed_memory


def test_keep_freed_memory_sets_glibc_malloc_once():
    if platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc only")
    assert keep_freed_memory() and keep_freed_memory()  # idempotent


def test_the_old_paths_name_the_same_module():
    import fastervoxelpose.training.allocator as training_path

    assert old_path is allocator and training_path is allocator
