"""Reused and aligned arrays (btfcl.core.memory), the planar copies made in them, and half
textures converted without a temporary as large as the data."""

import os
import platform
import subprocess
import sys
import threading

import numpy as np
import pytest

from btfcl.core import threads
from btfcl.core.memory import ALIGNMENT, Scratch, aligned_empty
from btfcl.core.precision import HALF_MAX, stored
from btfcl.models.fitter import planar_tile


@pytest.mark.parametrize("dtype", [np.float32, np.float16, np.float64, np.uint32])
def test_aligned_arrays_start_on_the_boundary(dtype):
    for shape in [(1,), (3, 5), (2, 7, 11)]:
        array = aligned_empty(shape, dtype)
        assert array.shape == shape and array.dtype == dtype
        assert array.ctypes.data % ALIGNMENT == 0 and array.flags.c_contiguous
        page = aligned_empty(shape, dtype, 4096)
        assert page.shape == shape and page.ctypes.data % 4096 == 0


def test_scratch_reuses_an_array_per_name_shape_and_thread():
    scratch = Scratch()
    first = scratch.array("planar", (4, 8))
    assert scratch.array("planar", (4, 8)) is first
    assert scratch.array("other", (4, 8)) is not first
    assert scratch.array("planar", (4, 8), np.float64).dtype == np.float64
    again = scratch.array("planar", (2, 8))
    assert again.shape == (2, 8) and scratch.array("planar", (2, 8)) is again
    elsewhere = []
    thread = threading.Thread(target=lambda: elsewhere.append(scratch.array("planar", (2, 8))))
    thread.start()
    thread.join()
    assert elsewhere[0] is not again


def test_planar_copies_in_a_reused_array_are_padded_with_zeros(rng):
    scratch = Scratch()
    tile = rng.random((2, 3, 4, 5, 3), dtype=np.float32)
    expected = planar_tile(tile, 8)
    assert expected.shape == (2, 3, 3, 24)
    np.testing.assert_array_equal(expected[..., :20],
                                  tile.reshape(2, 3, 20, 3).transpose(0, 1, 3, 2))
    assert not expected[..., 20:].any()
    scratch.array("planar", expected.shape)[...] = np.nan     # a previous tile's values
    reused = planar_tile(tile, 8, scratch)
    assert reused is scratch.array("planar", expected.shape)
    np.testing.assert_array_equal(reused, expected)


def test_half_textures_saturate_only_where_values_leave_the_range():
    values = np.array([[1e6, -1e6, np.nan], [np.inf, -np.inf, 1.5]], np.float32)
    np.testing.assert_array_equal(stored(values, "half"),
                                  np.array([[HALF_MAX, -HALF_MAX, np.nan],
                                            [HALF_MAX, -HALF_MAX, 1.5]], np.float16))
    assert stored(np.float32(7e5), "half") == np.float16(HALF_MAX)
    within = np.linspace(-HALF_MAX, HALF_MAX, 101, dtype=np.float32).reshape(101, 1)
    np.testing.assert_array_equal(stored(within, "half"), within.astype(np.float16))
    np.testing.assert_array_equal(stored(values, "float"), values)
    assert stored(values, "float").dtype == np.float32


REUSE_PROBE = """
import resource, sys
from concurrent.futures import ThreadPoolExecutor
import numpy as np
from btfcl.core.memory import reuse_freed_memory
if sys.argv[1] == "reuse":
    reuse_freed_memory()
def tile():                 # a 40 MiB tile, made and touched
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    data = np.ones(10 * 2**20, np.float32)
    return data, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start
faults = []
with ThreadPoolExecutor(max_workers=1) as reader:     # reads the next tile ahead
    current, _ = reader.submit(tile).result()
    for _ in range(6):
        following = reader.submit(tile)
        current, count = following.result()           # the last tile is freed here
        faults.append(count)
print(sum(faults[2:]))
"""


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="reuse_freed_memory tunes glibc's allocator, on Linux only")
def test_threads_reuse_freed_tiles_once_asked():
    # a process of its own: the allocator's settings hold for the whole process; without
    # glibc's MALLOC_ variables (a local cluster's nanny sets them in this one's environment)
    environ = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}

    def later_faults(mode: str) -> int:
        done = subprocess.run([sys.executable, "-c", REUSE_PROBE, mode], capture_output=True,
                              text=True, check=True, env=environ)
        return int(done.stdout)

    # glibc's default: a read-ahead thread's tile comes in fresh pages, a fault per page or
    # at least one per 2 MiB huge page; reused, the last four tiles take fewer than one's
    huge_pages = 40 * 2**20 // 2**21
    assert later_faults("reuse") < huge_pages and later_faults("default") >= 4 * huge_pages


RELEASE_PROBE = """
import os
import numpy as np
from btfcl.core.memory import release_kept_memory, reuse_freed_memory
reuse_freed_memory()
def resident_mib():
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
before = resident_mib()
tile = np.ones(50 * 2**20, np.float32)                  # 200 MiB, touched, then freed
del tile
kept = resident_mib() - before
release_kept_memory()
print(kept, resident_mib() - before)
"""


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="release_kept_memory trims glibc's heap, on Linux only")
def test_kept_memory_goes_back_to_the_system_once_released():
    environ = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    done = subprocess.run([sys.executable, "-c", RELEASE_PROBE], capture_output=True,
                          text=True, check=True, env=environ)
    kept, released = map(float, done.stdout.split())
    # the freed tile stays resident for the next one until released (MiB above the start)
    assert kept > 150 and released < 50


@pytest.mark.parametrize("length, cores", [(1, 4), (7, 2), (81, 2), (81, 3), (5, 8)])
def test_slabs_cover_the_range_once_in_order(monkeypatch, length, cores):
    monkeypatch.setattr(threads, "usable_cores", lambda: cores)
    parts = threads.slabs(length, cores)
    assert len(parts) == min(length, cores)
    assert [i for part in parts for i in range(part.start, part.stop)] == list(range(length))
    assert max(p.stop - p.start for p in parts) - min(p.stop - p.start for p in parts) <= 1
    assert threads.on_every_core(lambda part: (part.start, part.stop), length) == [
        (p.start, p.stop) for p in parts]


@pytest.mark.parametrize("precision", ["half", "float"])
def test_large_casts_on_every_core_equal_numpys(rng, monkeypatch, precision):
    # above PARALLEL_BYTES the cast goes in slabs of the first axis, one per core
    monkeypatch.setattr(threads, "usable_cores", lambda: 3)
    values = rng.normal(scale=100.0, size=(5, 1024, 1024)).astype(np.float32)
    assert values.nbytes > threads.PARALLEL_BYTES
    np.testing.assert_array_equal(stored(values, precision),
                                  values.astype(np.float16 if precision == "half" else np.float32))


def test_assign_of_overlapping_or_broadcast_values_equals_numpys(monkeypatch):
    monkeypatch.setattr(threads, "usable_cores", lambda: 3)
    n = threads.PARALLEL_BYTES // 4 + 1000          # past the threshold: slabs where allowed
    shifted, expected = np.arange(n, dtype=np.float32), np.arange(n, dtype=np.float32)
    threads.assign(shifted[1:], shifted[:-1])       # overlapping views: one copy, as NumPy's
    expected[1:] = expected[:-1].copy()
    np.testing.assert_array_equal(shifted, expected)
    row = np.arange(8, dtype=np.float32)
    broadcast = np.empty((n // 8, 8), np.float32)
    threads.assign(broadcast, row)
    np.testing.assert_array_equal(broadcast, np.broadcast_to(row, broadcast.shape))


def test_a_background_thread_runs_calls_in_order_and_hands_back_errors():
    with threads.BackgroundThread("test") as thread:
        order = [thread.submit(lambda k=k: k * k) for k in range(5)]
        failed = thread.submit(lambda: 1 / 0)
    assert [future.result() for future in order] == [0, 1, 4, 9, 16]
    with pytest.raises(ZeroDivisionError):
        failed.result()


# a call that never returns, as one waiting for a lock the interrupted main thread holds
STUCK_THREAD = """
import sys, threading
from btfcl.core.threads import BackgroundThread
with BackgroundThread("stuck") as thread:
    thread.submit(threading.Event().wait)
    sys.exit(3)                            # as the SIGTERM handler of the btfcl command does
"""


def test_neither_an_exception_nor_the_exit_waits_for_a_background_thread():
    done = subprocess.run([sys.executable, "-c", STUCK_THREAD], timeout=60)
    assert done.returncode == 3
