"""The instruction set the compiled library is built for, and whether this CPU runs it.

codegen builds for x86-64-v3 (AVX2, FMA, BMI2 ...) when the building CPU has it: the generated code
is straight-line scalar arithmetic between calls into libm, and VEX's three-operand instructions take
a fifth of its instructions out (register moves; measured in docs/performance.md, "Where a tick
goes"). The numbers do not change: -std=c99 keeps GCC from contracting a scalar a*b + c into a
fused multiply-add, and -mno-fma keeps its vectorizer from fusing a pair of them into one
vfmsubadd (GCC 12 does that even under -ffp-contract=off: seen in the segment functions, one
rounding fewer, docs/performance.md), so every operation rounds as before. The library then runs only on CPUs with
those features, so the manifest records the target and the runtime checks the CPU before it loads.

Pure standard library (codegen and the runtime both read it).
"""
from __future__ import annotations

import functools
import os
import platform
from pathlib import Path
from typing import Optional

BASELINE = "baseline"
V3 = "x86-64-v3"
TARGETS = (BASELINE, V3)
# /proc/cpuinfo's names for x86-64-v3's features beyond v2 (abm is LZCNT).
FEATURES = {BASELINE: (), V3: ("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave")}
FLAGS = {BASELINE: (), V3: ("-march=x86-64-v3", "-mno-fma")}
ENV = "GBMPC_ISA"   # "baseline" builds a library that runs on any x86-64 (or other) CPU
CPUINFO = Path("/proc/cpuinfo")


def cpu_features(cpuinfo: Path = CPUINFO) -> Optional[frozenset]:
    """The running CPU's feature flags, or None where they cannot be read (not Linux on x86-64)."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return None
    return _flags(str(cpuinfo))


@functools.lru_cache(maxsize=8)
def _flags(cpuinfo: str) -> Optional[frozenset]:
    """The flags line of cpuinfo, read once per process (every load_model asks)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "flags":
            return frozenset(value.split())
    return None


def missing(target: str, features: Optional[frozenset] = None) -> tuple:
    """The features `target` needs that this CPU lacks (all of them when the CPU cannot be read)."""
    need = FEATURES[target]
    have = cpu_features() if features is None else features
    if not need:
        return ()
    if have is None:
        return need
    return tuple(f for f in need if f not in have)


def choose(requested: Optional[str] = None) -> str:
    """The target to build for: $GBMPC_ISA if set, else x86-64-v3 when this CPU has it, else baseline."""
    value = requested if requested is not None else os.environ.get(ENV, "")
    if value:
        if value not in TARGETS:
            raise ValueError(f"{ENV}={value!r}: expected one of {', '.join(TARGETS)}")
        return value
    return V3 if not missing(V3) else BASELINE
