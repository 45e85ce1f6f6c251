"""The C compiler: which one, its version, the flags, and one call that builds the shared library."""
from __future__ import annotations

import os
import shlex
import subprocess
from pathlib import Path
from typing import Optional, Sequence

from contract import isa

from .errors import CompileError, CompilerNotFound

# Strict warnings, all errors. The generated code passes every warning here; two are left out
# because the generated code triggers them unavoidably:
#   -Wunused-parameter: every CasADi function has the fixed signature (arg, res, iw, w, mem) and
#     most use neither iw, w nor mem (the *_release(int mem) stubs never use mem);
#   -Wmissing-prototypes: the generated .c does not include its own header, so each exported
#     function (F_L, F_L_n_in, ...) is defined without a previous prototype.
# -std=c99 (ISO, not gnu99) also keeps GCC from contracting a*b+c into fused multiply-adds, so the
# library rounds like CasADi's own evaluation (the tests compare to 1e-12).
# -fno-semantic-interposition: CasADi's helpers (casadi_sq, casadi_fabs) are exported functions, and
# under -fPIC every call to them went through the PLT (88 calls per tick); with the flag GCC inlines
# them. The same operations, so the same numbers (docs/performance.md, "Where a tick goes").
# -fno-math-errno: the generated code never reads errno, so sqrt is the instruction itself and GCC
# may take sin and cos of one angle in one sincos call: the same correctly rounded sqrt, glibc's
# same sin and cos (the graphs and runs bit for bit), about 3 % off the guarded tick.
# -march=x86-64-v3 where the building CPU has it (contract/isa.py): VEX encodings, the same
# operations (no contraction under -std=c99), so the same numbers; the manifest records the target
# and the runtime refuses the library on a CPU without it. GBMPC_ISA=baseline builds a portable one.
# Not used: -march=native (its AVX-512 tuning made the plain tick slower than x86-64-v3) and
# -ffast-math (reassociation breaks the 1e-12 agreement and the NaN/inf semantics).
WARNINGS = ("-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wconversion", "-Wstrict-prototypes",
            "-Wdouble-promotion", "-Wcast-qual", "-Wundef", "-Werror", "-Wno-unused-parameter")
CFLAGS = ("-std=c99", "-O3", "-fPIC", "-fno-semantic-interposition", "-fno-math-errno") + WARNINGS
LDFLAGS = ("-shared",)
LIBS = ("-lm", "-pthread")   # -pthread: the estimator's worker thread (batch.c gbmpc_worker_*)


def compiler_command(cc: Optional[str] = None) -> list[str]:
    """The compiler as an argument list: --cc, else $CC, else `cc`. A value with spaces
    (CC="ccache gcc") is split like a shell would."""
    value = cc if cc is not None else os.environ.get("CC") or "cc"
    cmd = shlex.split(value)
    if not cmd:
        raise CompilerNotFound(f"empty compiler command {value!r}; set --cc or $CC")
    return cmd


def _head(text: str, lines: int = 60) -> str:
    """The first lines of a compiler's stderr (the first errors are the ones that matter)."""
    rows = text.strip().splitlines()
    if not rows:
        return "(empty)"
    more = f"\n... ({len(rows) - lines} more lines)" if len(rows) > lines else ""
    return "\n".join(rows[:lines]) + more


def _run(cmd: Sequence[str], error) -> subprocess.CompletedProcess:
    try:
        proc = subprocess.run(list(cmd), capture_output=True, text=True)
    except OSError as exc:
        raise CompilerNotFound(f"cannot run the C compiler: command {shlex.join(cmd)} failed: {exc}; "
                               "install a C compiler or pass --cc / set $CC") from exc
    if proc.returncode != 0:
        raise error(f"command {shlex.join(cmd)} failed with exit status {proc.returncode}\n"
                    f"stderr:\n{_head(proc.stderr)}")
    return proc


def compiler_version(cmd: Sequence[str]) -> str:
    """First line of `cc --version` (part of the source hash: another compiler means a rebuild)."""
    proc = _run(list(cmd) + ["--version"], CompilerNotFound)
    lines = (proc.stdout or proc.stderr).strip().splitlines()
    return lines[0].strip() if lines else "unknown"


def flags(target: str = isa.BASELINE) -> list[str]:
    return list(CFLAGS + isa.FLAGS[target] + LDFLAGS)


def target(cmd: Sequence[str]) -> str:
    """The instruction set to build for (contract.isa.choose), baseline when this compiler does not
    know it (GCC before 11, Clang before 12). A bad $GBMPC_ISA is a CompileError naming the fix."""
    try:
        chosen = isa.choose()
    except ValueError as exc:
        raise CompileError(f"{exc}; unset it or set {isa.ENV}=baseline") from None
    if chosen == isa.BASELINE:
        return chosen
    try:
        proc = subprocess.run(list(cmd) + list(isa.FLAGS[chosen]) + ["-x", "c", "-c", "-o", os.devnull, "-"],
                              input="int gbmpc_probe;\n", capture_output=True, text=True)
    except OSError:
        return isa.BASELINE
    return chosen if proc.returncode == 0 else isa.BASELINE


def compile_shared(cmd: Sequence[str], sources: Sequence[Path], include_dirs: Sequence[Path],
                   output: Path, target: str = isa.BASELINE) -> list[str]:
    """Compile sources into the shared library `output` for `target`; returns the command that ran."""
    full = (list(cmd) + flags(target) + [f"-I{d}" for d in include_dirs] + [str(s) for s in sources]
            + ["-o", str(output)] + list(LIBS))
    _run(full, CompileError)
    return full
