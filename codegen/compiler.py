"""The C compiler: which one, its version, the flags, and one call that builds the shared library."""
from __future__ import annotations

import os
import shlex
import subprocess
from pathlib import Path
from typing import Optional, Sequence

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
# Not used: -march=native (10-20 % faster F/G on this machine, mostly from FMA contraction, but the
# library would no longer run on another CPU and would round differently from CasADi) and
# -ffast-math (reassociation breaks the 1e-12 agreement and the NaN/inf semantics).
WARNINGS = ("-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wconversion", "-Wstrict-prototypes",
            "-Wdouble-promotion", "-Wcast-qual", "-Wundef", "-Werror", "-Wno-unused-parameter")
CFLAGS = ("-std=c99", "-O3", "-fPIC", "-fno-semantic-interposition", "-fno-math-errno") + WARNINGS
LDFLAGS = ("-shared",)
LIBS = ("-lm",)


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


def flags() -> list[str]:
    return list(CFLAGS + LDFLAGS)


def compile_shared(cmd: Sequence[str], sources: Sequence[Path], include_dirs: Sequence[Path],
                   output: Path) -> list[str]:
    """Compile sources into the shared library `output`; returns the command that ran."""
    full = (list(cmd) + flags() + [f"-I{d}" for d in include_dirs] + [str(s) for s in sources]
            + ["-o", str(output)] + list(LIBS))
    _run(full, CompileError)
    return full
