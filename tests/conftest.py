"""Shared fixtures for the test-suite: built model functions, parameters, seeded generators.

Kept generic on purpose; test modules define their own helpers.
"""
from __future__ import annotations

import numpy as np
import pytest

from model import functions as model_functions
from model import pinned as pinned_model
from model.params import Params


@pytest.fixture(scope="session")
def fns():
    """The named CasADi Functions of the floating-base model (default 'ldl' solver)."""
    return model_functions.by_name()


@pytest.fixture(scope="session")
def pinned():
    """The independent pinned-chain derivation: forward_L/R -> (vdot, lam, kinetic, potential)."""
    return pinned_model.functions()


@pytest.fixture(scope="session")
def p_default():
    """The default (docs/conventions.md table) parameter vector, in LAYOUT order, as a float array."""
    return np.array(Params().vector(), dtype=float)


@pytest.fixture
def make_rng():
    """Factory of seeded generators: make_rng(seed) -> numpy Generator. Seeds keep tests repeatable."""
    def factory(seed: int = 0) -> np.random.Generator:
        return np.random.default_rng(seed)
    return factory


@pytest.fixture(scope="session")
def model():
    """The compiled library (`make test` builds it first; codegen.build is then a no-op)."""
    import io

    import codegen
    import runtime
    codegen.build(output=io.StringIO())
    return runtime.load_model()


@pytest.fixture(scope="session")
def default_build(model, tmp_path_factory):
    """The default graph build, once per session: (build result, path of its graph file)."""
    from graphbuild import build, config
    out = tmp_path_factory.mktemp("graphs") / "graphs.h5"
    cfg = config.default()
    r = build.run(model, cfg, out=None, progress=False)
    build.write(out, model, cfg, r)
    return r, out


@pytest.fixture(scope="session")
def graphs(model, default_build):
    import runtime
    return runtime.load_graphs(default_build[1], model=model)


@pytest.fixture(scope="session")
def nelder_mead_graphs(model, tmp_path_factory):
    """The graphs of configs/nelder-mead.toml (the default build before the robust design), once per
    session: the cases the controller's rules were made for happen on them."""
    from pathlib import Path

    import runtime
    from graphbuild import build, config
    out = tmp_path_factory.mktemp("nelder-mead") / "graphs.h5"
    cfg = config.load(Path(__file__).resolve().parent.parent / "configs" / "nelder-mead.toml")
    r = build.run(model, cfg, out=None, progress=False)
    assert r.ok
    build.write(out, model, cfg, r)
    return runtime.load_graphs(out, model=model)
