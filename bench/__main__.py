"""python -m bench [NAME ...]: run the named benchmarks (default: all)."""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Optional, Sequence

from . import BENCHMARKS


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", metavar="NAME", help=f"one of {', '.join(BENCHMARKS)}")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in BENCHMARKS]
    if unknown:
        print(f"bench: unknown benchmark {', '.join(unknown)}; expected {', '.join(BENCHMARKS)}",
              file=sys.stderr)
        return 2
    for name in args.names or list(BENCHMARKS):
        print(f"== bench {name}")
        importlib.import_module(BENCHMARKS[name]).run(sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
