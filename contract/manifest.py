"""The build manifest (build/manifest.json) and the source hash that decides whether a build is stale.

Pure standard library: codegen writes the manifest and imports `source_hash` from here; the runtime
reads the manifest and recomputes the hash when the model and codegen sources sit next to it (a repo
checkout), so a library built from other sources is refused rather than silently used. Schema 2 adds
the layouts (contract/layouts.py) the library was generated with.
"""
from __future__ import annotations

import ast
import hashlib
import json
from pathlib import Path

SCHEMA_VERSION = 2
LIBRARY_NAME = "libgbmpc.so"
MANIFEST_NAME = "manifest.json"
# The modules that generate the library: codegen's driver and the model's function table. What they
# import inside the project (found by reading their import statements) is hashed with them, so a
# test-only module such as model/pinned.py is not, and a new module the model starts to use is.
ROOT_MODULES = ("codegen.library", "model.functions")
PROJECT_PACKAGES = ("model", "codegen", "contract")
C_SOURCES = ("codegen/batch.c",)


def repo_root() -> Path:
    """The folder that holds the contract package (and, in a checkout, model/ and codegen/)."""
    return Path(__file__).resolve().parent.parent


def _module_file(root: Path, name: str):
    base = root.joinpath(*name.split("."))
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def _imports(tree, package: str, packages=PROJECT_PACKAGES) -> set:
    """Project modules (in `packages`) named by a module's import statements (absolute and relative)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)   # `from pkg import module`
    return {m for m in out if m.split(".")[0] in packages}


def source_files(root: Path, roots=ROOT_MODULES, packages=PROJECT_PACKAGES, c_sources=C_SOURCES) -> list[Path]:
    """The files the library is generated from: ROOT_MODULES, every project module they import
    (transitively, with the packages' __init__), and C_SOURCES; sorted by relative path. Empty when
    the sources are not there (an installed runtime). Other roots, packages and C sources: the
    same for another stage's code (graphbuild/fingerprint.py)."""
    root = Path(root)
    seen, todo = {}, list(roots)
    while todo:
        name = todo.pop()
        f = _module_file(root, name)
        if f is None or f in seen.values():
            continue
        seen[name] = f
        package = name if f.name == "__init__.py" else name.rpartition(".")[0]
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]   # parent packages run first
        todo += sorted(_imports(ast.parse(f.read_bytes(), str(f)), package, packages))
    if not seen:
        return []
    files = set(seen.values()) | {root / c for c in c_sources if (root / c).is_file()}
    return sorted(files, key=lambda f: f.relative_to(root).as_posix())


def sources_present(root: Path) -> bool:
    root = Path(root)
    return all(_module_file(root, m) is not None for m in ROOT_MODULES)


def source_hash(root: Path, *, casadi_version: str, compiler_version: str, flags, solver: str) -> str:
    """sha256 over the source files' relative paths and bytes, then the tool versions, the compiler
    flags and the solver. Each part is length-prefixed so that no two inputs hash alike."""
    return files_hash(root, source_files(root), [b"casadi=" + casadi_version.encode(),
                                                 b"compiler=" + compiler_version.encode(),
                                                 b"flags=" + "\x1f".join(flags).encode(),
                                                 b"solver=" + solver.encode()])


def files_hash(root: Path, files, tags) -> str:
    """sha256 over each file's path relative to root and its bytes, then the tags (bytes), every
    part length-prefixed."""
    root = Path(root)
    h = hashlib.sha256()

    def part(data: bytes):
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)

    for f in files:
        part(f.relative_to(root).as_posix().encode())
        part(f.read_bytes())
    for t in tags:
        part(t)
    return h.hexdigest()


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_manifest(path: Path) -> dict:
    """The parsed manifest; raises OSError when it cannot be read, ValueError when it is not JSON."""
    with open(path, encoding="utf-8") as fh:
        data = json.load(fh)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data
