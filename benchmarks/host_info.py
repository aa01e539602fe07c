"""The CPU a benchmark ran on, for its results file (every benchmark records it).

Why: the shared host changes between sessions, and CPUs of other families (AVX-512 or not) run
the same code at different speeds, so a figure means little without the CPU that gave it.
"""

from __future__ import annotations

import platform
from pathlib import Path


def host_cpu() -> dict:
    """The CPU this runs on: /proc/cpuinfo's model name, family and model, and its widest vector
    instructions (XLA:CPU compiles for them, so they set both speed and rounding)."""
    fields: dict = {}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {"model_name": platform.processor() or platform.machine()}
    for line in text.split("\n\n", 1)[0].splitlines():
        key, _, value = line.partition(":")
        fields[key.strip()] = value.strip()
    flags = set(fields.get("flags", "").split())
    return {"model_name": fields.get("model name"), "vendor": fields.get("vendor_id"),
            "family": fields.get("cpu family"), "model": fields.get("model"),
            "mhz": fields.get("cpu MHz"),
            "vector_isa": [f for f in ("avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")
                           if f in flags]}
