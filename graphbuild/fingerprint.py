"""Whether a graph file is the one a build would write now, so that `python -m graphbuild` (and
`make graphs`, `make demo`) can leave an up-to-date file alone, as `python -m codegen` does its library.

A file is up to date when it loads and checks against the compiled library (its checksum and
library hash: contract/graphfile.py), its configuration is the build's (the same TOML text), and
it was written by the same build code: `builder_hash`, the SHA-256 of the sources a build runs
(the command's module and every project module it imports) and the numpy and scipy versions the
optimizer's numbers depend on, stored as the extra root attribute BUILDER_HASH."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy
import scipy

from contract import manifest

ROOT = manifest.repo_root()
# The build's command and what it imports of the project (read from the import statements, as the
# library's source hash is: contract/manifest.py)
BUILD_ROOTS = ("graphbuild.__main__",)
BUILD_PACKAGES = ("graphbuild", "contract", "runtime", "model")
BUILDER_HASH = "builder_hash"


def builder_files() -> list:
    """The sources builder_hash covers, sorted by path."""
    return manifest.source_files(ROOT, roots=BUILD_ROOTS, packages=BUILD_PACKAGES, c_sources=())


def builder_hash() -> str:
    """SHA-256 (hex) of the build's sources (paths and bytes) and numpy's and scipy's versions."""
    return manifest.files_hash(ROOT, builder_files(), [b"numpy=" + numpy.__version__.encode(),
                                                       b"scipy=" + scipy.__version__.encode()])


def up_to_date(path, model, config_toml: str) -> Optional[str]:
    """Why the graph file at `path` needs no rebuild for `model` and the configuration `config_toml`
    (graphbuild.config.to_toml), or None when it does (missing, unreadable, corrupt, built for another
    library, another configuration or other build code)."""
    from contract.graphfile import GraphFileError, load_graphs
    path = Path(path)
    if not path.is_file():
        return None
    try:
        gs = load_graphs(path, model=model)
    except GraphFileError:
        return None
    if gs.config != config_toml or gs.extra.get(BUILDER_HASH) != builder_hash():
        return None
    return (f"library {gs.library_hash[:12]}, the same configuration and build code, "
            f"built {gs.created}")
