"""python -m codegen [--build-dir DIR] [--solver ldl|qr] [--force] [--cc CC]"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

from .errors import CodegenError
from .library import SOLVERS, build, default_build_dir


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen", description=__doc__.splitlines()[0])
    ap.add_argument("--build-dir", type=Path, default=default_build_dir(),
                    help="where libgbmpc.so and manifest.json go (default: %(default)s)")
    ap.add_argument("--solver", choices=SOLVERS, default="ldl",
                    help="linear solver inside the dynamics (default: %(default)s)")
    ap.add_argument("--force", action="store_true", help="rebuild even when up to date")
    ap.add_argument("--cc", default=None, help="C compiler command (default: $CC or cc)")
    args = ap.parse_args(argv)
    try:
        build(args.build_dir, solver=args.solver, force=args.force, cc=args.cc)
    except CodegenError as exc:
        print(f"codegen: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
