"""What the machine's hardware offers, detected rather than guessed from a model name, and the
thread policy that follows from it."""

from __future__ import annotations

import os
from pathlib import Path

BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> set[str]:
    """The CPU feature flags the kernel reports (empty where there is no /proc/cpuinfo)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith(("flags", "Features")):
            return set(line.split(":", 1)[1].split())
    return set()


def cpu_description(cpuinfo: str | Path = "/proc/cpuinfo") -> dict:
    """The CPU a run trained on, for its config.json: the same config trains at another speed, and
    in bf16 under ``auto``, on another kind of CPU, and a number is only as good as the machine it
    names (what `lscpu` shows: model name, family and model, the cores, and the vector units that
    change which kernels run). Fields the kernel does not report are None."""
    import platform

    fields: dict[str, str] = {}
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            key, sep, value = line.partition(":")
            if sep and key.strip() in ("model name", "cpu family", "model") and key.strip() not in fields:
                fields[key.strip()] = value.strip()
    except OSError:
        pass
    flags = cpu_flags(cpuinfo)
    return {"model_name": fields.get("model name") or platform.processor() or None,
            "family": fields.get("cpu family"), "model": fields.get("model"), "cores": os.cpu_count(),
            "avx512": "avx512f" in flags, "bf16_matrix_units": bool(flags & set(BF16_CPU_FLAGS))}


def has_bf16_matrix_units(cpuinfo: str | Path = "/proc/cpuinfo") -> bool:
    """AMX or AVX512-BF16: where bfloat16 matmuls run natively on this CPU."""
    return bool(cpu_flags(cpuinfo) & set(BF16_CPU_FLAGS))


def resolve_precision(precision: str, device: str = "cpu", cpuinfo: str | Path = "/proc/cpuinfo") -> str:
    """``auto`` -> ``bf16`` on a GPU or a CPU with bf16 matrix units, ``fp32`` elsewhere."""
    if precision != "auto":
        return precision
    if str(device).startswith("cuda"):
        return "bf16"
    return "bf16" if has_bf16_matrix_units(cpuinfo) else "fp32"



def usable_cores() -> int:
    """The cores this process may run on (its affinity mask, which a container or ``taskset`` may
    narrow), not the machine's count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def torch_threads(requested: int = 0) -> int:
    """Torch threads for one training process: ``requested`` capped at the usable cores, or with
    0 (auto) the usable cores. More threads than cores only makes them wait for each other; a run
    matrix gives each of its workers one thread itself (bench/matrix.py)."""
    cores = usable_cores()
    return min(requested, cores) if requested else cores


def available_memory(meminfo: str | Path = "/proc/meminfo") -> int:
    """Bytes this machine can still give a process (MemAvailable; the physical free pages where
    there is no /proc/meminfo)."""
    try:
        for line in Path(meminfo).read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 2**62  # unknown: no bound


#: glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def keep_freed_memory(mmap_threshold: int = 32 * 2**20, trim_threshold: int = 2**30) -> bool:
    """Ask glibc's allocator to keep freed blocks for reuse instead of handing them back to the
    kernel, so that the update's tensors (a few MB each, allocated and freed in every minibatch)
    do not page-fault their memory in again on every use. Measured on the 2-core AMD EPYC: 150,000
    to 300,000 page faults and 0.5-1.1 s of system time per PPO update at the paper's settings,
    against none once set (docs/performance.md). Blocks up to ``mmap_threshold`` come from the
    heap (glibc's maximum, 32 MB on 64-bit); the heap's top is returned only beyond
    ``trim_threshold``. No effect on any number computed. False where the C library is not glibc."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, mmap_threshold)) and bool(mallopt(_M_TRIM_THRESHOLD, trim_threshold))


def cpu_summary(cpu: dict | None = None) -> str:
    """One line naming the CPU a benchmark ran on (what `lscpu` would say that changes its numbers)."""
    cpu = cpu_description() if cpu is None else cpu
    yn = lambda flag: "yes" if cpu.get(flag) else "no"  # noqa: E731
    return (f"{cpu.get('model_name')} (family {cpu.get('family')}, model {cpu.get('model')}, "
            f"AVX-512 {yn('avx512')}, bf16 units {yn('bf16_matrix_units')})")
