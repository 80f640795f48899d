"""What the machine's hardware offers, detected rather than guessed from a model name."""

from __future__ import annotations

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

