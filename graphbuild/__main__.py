"""`python -m graphbuild`: build the graph file from a configuration (defaults = the paper + braking gait)."""
from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

from . import build, config, fingerprint
from .config import ConfigError
from .errors import GraphBuildError

DEFAULT_OUT = Path(__file__).resolve().parent.parent / "build" / "graphs.h5"


def _override(text):
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"override {text!r} must look like key=value, e.g. n_steps=50")
    try:
        return key.strip(), tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key.strip(), value


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m graphbuild", description=__doc__)
    ap.add_argument("--config", type=Path, help="TOML build configuration (default: built-in defaults)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"graph file to write (default {DEFAULT_OUT})")
    ap.add_argument("--set", dest="overrides", action="append", type=_override, default=[], metavar="KEY=VALUE",
                    help="override a top-level setting, e.g. --set n_steps=50 --set R_scale=1.0")
    ap.add_argument("--build-dir", type=Path, help="where the compiled library is (default: build/)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    ap.add_argument("--force", action="store_true", help="rebuild even when the graph file is up to date")
    args = ap.parse_args(argv)
    try:
        cfg = config.load(args.config, dict(args.overrides))
    except ConfigError as exc:
        print(f"graphbuild: configuration error: {exc}", file=sys.stderr)
        return 2
    print(f"gaits: {', '.join(g.name for g in cfg.gaits)}: {cfg.gaits_note}")
    import runtime
    try:
        model = runtime.load_model(args.build_dir)
    except (FileNotFoundError, RuntimeError) as exc:
        print(f"graphbuild: {exc}", file=sys.stderr)
        return 2
    if not args.force:
        why = fingerprint.up_to_date(args.out, model, config.to_toml(cfg))
        if why is not None:
            print(f"graphbuild: {args.out} up to date ({why}); --force rebuilds it")
            return 0
    try:
        result = build.run(model, cfg, out=None, progress=not args.no_progress)
    except GraphBuildError as exc:
        print(f"graphbuild: {exc}", file=sys.stderr)
        return 1
    lines = []
    build.report(result, out=lambda text: (print(text), lines.append(text)), cfg=cfg)
    from . import diagnose
    stale = diagnose.report_path(args.out)
    if not result.ok:
        found = diagnose.problems(result, cfg)
        found += build.outside_bands(result)
        path = diagnose.write_report(args.out, result, cfg, lines, found)
        print("graphbuild: no graph file written:\n" + "\n".join(f"  - {p}" for p in found)
              + f"\ngraphbuild: diagnostic report in {path}", file=sys.stderr)
        return 1
    if stale.exists():
        stale.unlink()   # an earlier failure's report no longer applies
    build.write(args.out, model, cfg, result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
