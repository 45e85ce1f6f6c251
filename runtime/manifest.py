"""The build manifest (build/manifest.json) and the source hash that decides whether a build is stale.

Pure standard library: codegen writes the manifest and imports `source_hash` from here; the runtime
reads the manifest and recomputes the hash when the model and codegen sources sit next to it (a repo
checkout), so a library built from other sources is refused rather than silently used.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

SCHEMA_VERSION = 1
LIBRARY_NAME = "libgbmpc.so"
MANIFEST_NAME = "manifest.json"
# Source folders (relative to the repo root) whose files define what the library computes.
SOURCE_DIRS = ("model", "codegen")
SOURCE_SUFFIXES = (".py", ".c")


def repo_root() -> Path:
    """The folder that holds the runtime package (and, in a checkout, model/ and codegen/)."""
    return Path(__file__).resolve().parent.parent


def source_files(root: Path) -> list[Path]:
    """model/*.py and codegen/*.py (and codegen/*.c, compiled into the same library), sorted by
    relative path. Empty when the sources are not there (an installed runtime)."""
    root = Path(root)
    files = []
    for d in SOURCE_DIRS:
        folder = root / d
        if folder.is_dir():
            files += [f for f in folder.iterdir() if f.is_file() and f.suffix in SOURCE_SUFFIXES]
    return sorted(files, key=lambda f: f.relative_to(root).as_posix())


def sources_present(root: Path) -> bool:
    root = Path(root)
    return all((root / d).is_dir() and any((root / d).glob("*.py")) for d in SOURCE_DIRS)


def source_hash(root: Path, *, casadi_version: str, compiler_version: str, flags, solver: str) -> str:
    """sha256 over the source files' relative paths and bytes, then the tool versions, the compiler
    flags and the solver. Each part is length-prefixed so that no two inputs hash alike."""
    root = Path(root)
    h = hashlib.sha256()

    def part(data: bytes):
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)

    for f in source_files(root):
        part(f.relative_to(root).as_posix().encode())
        part(f.read_bytes())
    part(b"casadi=" + casadi_version.encode())
    part(b"compiler=" + compiler_version.encode())
    part(b"flags=" + "\x1f".join(flags).encode())
    part(b"solver=" + solver.encode())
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
