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
    """The default (MODEL.md table) parameter vector, in LAYOUT order, as a float array."""
    return np.array(Params().vector(), dtype=float)


@pytest.fixture
def make_rng():
    """Factory of seeded generators: make_rng(seed) -> numpy Generator. Seeds keep tests repeatable."""
    def factory(seed: int = 0) -> np.random.Generator:
        return np.random.default_rng(seed)
    return factory
