"""Process-wide compute settings: how many intra-op threads torch uses, and how the C heap
keeps the memory of freed tensors.

Every building command sets them explicitly (``--threads``), because torch's own default (all
cores) is wrong as soon as two processes share a machine: their OpenMP threads spin-wait on the
same cores and an update runs 10-40x slower (docs/design.md §9.2).
"""

from __future__ import annotations

import os
import sys

THREADS_ENV = "DOMAIN_PIPE_THREADS"


def available_cores() -> int:
    """The CPUs this process may run on (its affinity mask, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def requested_threads() -> int | None:
    """The thread count the environment asks for: $DOMAIN_PIPE_THREADS, else $OMP_NUM_THREADS
    (a positive integer), else None."""
    for name in (THREADS_ENV, "OMP_NUM_THREADS"):
        value = os.environ.get(name, "").strip()
        if value.isdigit() and int(value) > 0:
            return int(value)
    return None


def default_threads(workers: int = 1) -> int:
    """Threads per worker so that ``workers`` × threads ≤ cores (at least 1): $DOMAIN_PIPE_THREADS,
    else $OMP_NUM_THREADS, else available cores // workers."""
    return requested_threads() or max(1, available_cores() // max(1, workers))


def set_threads(threads: int | None = None, workers: int = 1) -> int:
    """Set torch's intra-op threads to ``threads`` (None: ``default_threads(workers)``).

    Where torch is not imported yet this only sets $OMP_NUM_THREADS, which torch reads when it
    starts, so a command that never needs torch does not pay for importing it.

    Returns: the number set.
    """
    count = threads if threads is not None else default_threads(workers)
    if count < 1:
        raise ValueError(f"threads must be >= 1, got {count}")
    retain_freed_memory()
    os.environ["OMP_NUM_THREADS"] = str(count)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(count)
    return count


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
_HEAP_LIMIT = 1 << 30  # blocks below 1 GiB come from the heap and stay there once freed


def retain_freed_memory() -> bool:
    """Keep freed tensor memory in this process's heap (glibc ``mallopt``), so that an update's
    large temporaries reuse it instead of mapping fresh pages (each page faulted in and zeroed by
    the kernel) on every step: torch's CPU allocator has no cache of its own. Measured +11-17 %
    updates/s for DOMAIN at the smoke and paper sizes (docs/design.md §5.5); the cost is that
    the process keeps its peak heap until it exits. A no-op off glibc.

    Returns: whether the setting was made.
    """
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl or another libc: nothing to set
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _HEAP_LIMIT)) and bool(
        mallopt(_M_TRIM_THRESHOLD, _HEAP_LIMIT)
    )


def runtime_info() -> dict:
    """What a manifest records of this process's compute settings (torch already imported):
    its thread count, the vector unit ATen's kernels dispatch to ("AVX512", "AVX2"; pinned by
    $ATEN_CPU_CAPABILITY) and MKL's code path ($MKL_CBWR, None when unpinned). Two CPUs give
    one build's bytes only on one kernel path (docs/design.md §9.5)."""
    torch = sys.modules.get("torch")
    if torch is None:
        return {}
    return {
        "torch_threads": torch.get_num_threads(),
        "cpu_kernels": torch.backends.cpu.get_cpu_capability(),
        "mkl_cbwr": os.environ.get("MKL_CBWR") or None,
    }
