"""Atomic file writes: write a temporary file in the target's folder, then rename it into place, so a
reader never sees a half-written summary, figure or animation."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def target(path, suffix: str = ""):
    """Yield a temporary path next to `path`; on success rename it to `path`, on error delete it.
    suffix: the temporary file's extension (writers such as matplotlib pick the format by it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp makes the file private (0600); give it the permissions a plain open() would.
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text(path, text: str) -> None:
    with target(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
