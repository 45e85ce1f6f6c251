"""Generate C for every function of model.functions.build(solver), compile it with batch.c into one
shared library, and write the manifest next to it. Rebuild only when the source hash changed.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional, TextIO

import casadi as ca

from contract import isa, layouts
from model import functions as model_functions
from model.params import LAYOUT, Params
from contract import manifest as mf

from . import compiler, lanes
from .errors import CodegenError

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
BATCH_SOURCE = HERE / "batch.c"
C_NAME = "gbmpc_model"  # generated gbmpc_model.c / gbmpc_model.h (kept in the build dir to read)
LANES_NAME = "gbmpc_lanes.c"   # the lane variants (codegen/lanes.py), kept beside them
CASADI_INT = "long long int"
SOLVERS = ("ldl", "qr")


@dataclasses.dataclass(frozen=True)
class BuildResult:
    built: bool            # False: the existing build was up to date
    library: Path
    manifest: Path
    source_hash: str
    seconds: float
    reason: str            # why it rebuilt, or "up to date"


def default_build_dir() -> Path:
    return REPO / "build"


def _shape(sp: ca.Sparsity) -> list[int]:
    if not sp.is_dense():
        raise CodegenError(f"sparse input/output ({sp.size1()}x{sp.size2()}, nnz {sp.nnz()}); "
                           "the runtime expects dense ones")
    return [sp.size1(), sp.size2()]


def describe(functions) -> list[dict]:
    """The manifest's function table: names and (rows, cols) of every input and output, in order."""
    return [{
        "name": f.name(),
        "inputs": [{"name": f.name_in(i), "shape": _shape(f.sparsity_in(i))} for i in range(f.n_in())],
        "outputs": [{"name": f.name_out(i), "shape": _shape(f.sparsity_out(i))} for i in range(f.n_out())],
    } for f in functions]


def check_signatures(functions, param_layout) -> None:
    """Every generated function has exactly the inputs and outputs the contract defines
    (contract.layouts.signatures), by name, order and shape; the runtime reads them by those names."""
    want = layouts.signatures(param_layout)
    have = {e["name"]: (tuple((i["name"], tuple(i["shape"])) for i in e["inputs"]),
                        tuple((o["name"], tuple(o["shape"])) for o in e["outputs"])) for e in describe(functions)}
    missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
    if missing or extra:
        raise CodegenError(f"model.functions and contract.layouts.signatures disagree: missing {missing}, "
                           f"not in the contract {extra}")
    for name, sig in want.items():
        if have[name] != sig:
            raise CodegenError(f"function {name!r} has inputs/outputs {have[name]}; the contract "
                               f"(contract/layouts.py) defines {sig}")


def expected_hash(solver: str, cc_cmd: list[str], target: str = isa.BASELINE) -> tuple[str, str]:
    """(source hash, compiler version) for a build with this solver, compiler and instruction set."""
    version = compiler.compiler_version(cc_cmd)
    h = mf.source_hash(REPO, casadi_version=ca.__version__, compiler_version=version,
                       flags=compiler.flags(target), solver=solver)
    return h, version


def stale_reason(build_dir: Path, source_hash: str) -> Optional[str]:
    """None when build_dir holds a library made from exactly these sources, else why not."""
    lib, man = build_dir / mf.LIBRARY_NAME, build_dir / mf.MANIFEST_NAME
    if not man.is_file() or not lib.is_file():
        return "no library yet"
    try:
        data = mf.read_manifest(man)
    except (OSError, ValueError) as exc:
        return f"manifest unreadable ({exc})"
    if data.get("schema_version") != mf.SCHEMA_VERSION:
        return f"manifest schema {data.get('schema_version')!r} != {mf.SCHEMA_VERSION}"
    if data.get("source_hash") != source_hash:
        return "source hash changed"
    if data.get("library_sha256") != mf.sha256_file(lib):
        return "library bytes differ from the manifest"
    return None


def generate(functions, folder: Path) -> Path:
    """Write gbmpc_model.c and .h into folder; returns the .c path."""
    cg = ca.CodeGenerator(C_NAME + ".c", {"with_header": True, "casadi_real": "double",
                                          "casadi_int": CASADI_INT})
    for f in functions:
        cg.add(f)
    cg.generate(str(folder) + os.sep)
    header = (folder / (C_NAME + ".h")).read_text()
    m = re.search(r"#define casadi_int (.+)", header)
    if m is None or m.group(1).strip() != CASADI_INT:
        raise CodegenError(f"generated header defines casadi_int as {m and m.group(1)!r}, "
                           f"expected {CASADI_INT!r}")
    return folder / (C_NAME + ".c")


def build(build_dir: Optional[Path] = None, solver: str = "ldl", force: bool = False,
          cc: Optional[str] = None, output: Optional[TextIO] = None) -> BuildResult:
    """Build (or confirm up to date) build_dir/libgbmpc.so and build_dir/manifest.json."""
    out = output if output is not None else sys.stdout
    t0 = time.perf_counter()
    if solver not in SOLVERS:
        raise CodegenError(f"unknown solver {solver!r}; expected one of {SOLVERS}")
    build_dir = Path(build_dir) if build_dir is not None else default_build_dir()
    cc_cmd = compiler.compiler_command(cc)
    target = compiler.target(cc_cmd)
    source_hash, cc_version = expected_hash(solver, cc_cmd, target)
    lib, man = build_dir / mf.LIBRARY_NAME, build_dir / mf.MANIFEST_NAME
    reason = "--force" if force else stale_reason(build_dir, source_hash)
    if reason is None:
        dt = time.perf_counter() - t0
        print(f"codegen: {lib} up to date (source hash {source_hash[:12]}, solver {solver}, {target}), "
              f"checked in {dt:.2f} s", file=out)
        return BuildResult(False, lib, man, source_hash, dt, "up to date")

    build_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".codegen-", dir=build_dir))
    try:
        t1 = time.perf_counter()
        functions = model_functions.build(solver)
        check_signatures(functions, LAYOUT)
        c_file = generate(functions, tmp)
        lanes_file = tmp / LANES_NAME
        lanes_file.write_text(lanes.source(functions, layouts.LANED, C_NAME + ".h"), encoding="utf-8")
        t2 = time.perf_counter()
        tmp_lib = tmp / mf.LIBRARY_NAME
        compiler.compile_shared(cc_cmd, [c_file, lanes_file, BATCH_SOURCE], [tmp], tmp_lib, target)
        t3 = time.perf_counter()
        manifest = {
            "schema_version": mf.SCHEMA_VERSION,
            "library": mf.LIBRARY_NAME,
            "library_sha256": mf.sha256_file(tmp_lib),
            "source_hash": source_hash,
            "solver": solver,
            "casadi_version": ca.__version__,
            "compiler": cc_cmd,
            "compiler_version": cc_version,
            "flags": compiler.flags(target),
            "isa": target,
            "casadi_int": CASADI_INT,
            "casadi_real": "double",
            "param_layout": list(LAYOUT),
            "param_defaults": list(Params().vector()),
            "layouts": layouts.manifest(),
            "functions": describe(functions),
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        }
        tmp_man = tmp / mf.MANIFEST_NAME
        tmp_man.write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
        # The library first, the manifest last: a reader never sees a new manifest with an old library.
        for name in (C_NAME + ".c", C_NAME + ".h", LANES_NAME, mf.LIBRARY_NAME, mf.MANIFEST_NAME):
            os.replace(tmp / name, build_dir / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    dt = time.perf_counter() - t0
    print(f"codegen: built {lib} ({len(functions)} functions, solver {solver}, {target}; {reason}) in {dt:.1f} s "
          f"(generate {t2 - t1:.1f} s, compile {t3 - t2:.1f} s)", file=out)
    return BuildResult(True, lib, man, source_hash, dt, reason)
