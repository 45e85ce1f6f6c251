"""Physical parameters of the biped: one named vector, its layout defined here once.

The layout is stored with every compiled library and graph file, so a consumer can refuse data
built for another layout. Legs are kept apart (left/right) so that a model-error study can
perturb each parameter on its own; the paper's robot is symmetric.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
from pathlib import Path

from .errors import ParamError

# Order of the parameter vector p. Units: kg, m, m/s^2.
LAYOUT = (
    "m_body", "l_body",
    "m_thigh_l", "m_thigh_r", "m_shank_l", "m_shank_r",
    "l_thigh_l", "l_thigh_r", "l_shank_l", "l_shank_r",
    "w_heel", "w_toe", "g",
)
UNITS = {name: ("kg" if name.startswith("m_") else "m/s^2" if name == "g" else "m") for name in LAYOUT}

# Names that set both legs at once (the paper's table has one value per link kind).
PAIRED = {
    "m_thigh": ("m_thigh_l", "m_thigh_r"),
    "m_shank": ("m_shank_l", "m_shank_r"),
    "l_thigh": ("l_thigh_l", "l_thigh_r"),
    "l_shank": ("l_shank_l", "l_shank_r"),
}


@dataclasses.dataclass(frozen=True)
class Params:
    """Paper Table 1 (docs/conventions.md) as defaults. Masses in kg, lengths in m, g in m/s^2."""

    m_body: float = 20.0
    l_body: float = 0.50
    m_thigh_l: float = 10.0
    m_thigh_r: float = 10.0
    m_shank_l: float = 10.0
    m_shank_r: float = 10.0
    l_thigh_l: float = 0.40
    l_thigh_r: float = 0.40
    l_shank_l: float = 0.40
    l_shank_r: float = 0.40
    w_heel: float = 0.15
    w_toe: float = 0.15
    g: float = 9.81

    def __post_init__(self):
        for name in LAYOUT:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ParamError(f"parameter {name!r} must be a number ({UNITS[name]}), got {value!r}")
            if not math.isfinite(value) or value <= 0.0:
                raise ParamError(
                    f"parameter {name!r} must be finite and positive ({UNITS[name]}), got {value!r}")
            object.__setattr__(self, name, float(value))

    @classmethod
    def from_fields(cls, **fields) -> "Params":
        """Defaults with named fields changed; paired names (m_thigh, ...) set both legs."""
        return cls().replace(**fields)

    def replace(self, **fields) -> "Params":
        return dataclasses.replace(self, **expand_fields(fields))

    def vector(self):
        return [getattr(self, name) for name in LAYOUT]

    @classmethod
    def from_vector(cls, p) -> "Params":
        p = list(p)
        if len(p) != len(LAYOUT):
            raise ParamError(f"parameter vector must have {len(LAYOUT)} entries {LAYOUT}, got {len(p)}")
        return cls(**dict(zip(LAYOUT, (float(x) for x in p))))

    @classmethod
    def from_toml(cls, path) -> "Params":
        """Load from a TOML file: a table of fields (top level or under [robot])."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ParamError(f"parameter file {path} does not exist") from None
        except UnicodeDecodeError as exc:
            raise ParamError(f"parameter file {path} is not valid TOML (not UTF-8): {exc}") from None
        except OSError as exc:
            raise ParamError(f"parameter file {path} cannot be read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ParamError(f"parameter file {path} is not valid TOML: {exc}") from None
        if set(data) == {"robot"} and isinstance(data["robot"], dict):
            data = data["robot"]
        return cls.from_mapping(data, where=str(path))

    @classmethod
    def from_mapping(cls, data: dict, where: str = "parameters") -> "Params":
        try:
            return cls().replace(**data)
        except ParamError as exc:
            raise ParamError(f"{where}: {exc}") from None


def expand_fields(fields: dict) -> dict:
    """Map paired names to both legs and reject unknown names."""
    out = {}
    for key, value in fields.items():
        if key in PAIRED:
            for k in PAIRED[key]:
                out[k] = value
        elif key in LAYOUT:
            out[key] = value
        else:
            known = ", ".join(list(LAYOUT) + list(PAIRED))
            raise ParamError(f"unknown parameter {key!r}; known: {known}")
    return out


def mirror_vector(p):
    """The parameter vector of the mirrored robot (left and right legs swapped)."""
    p = list(p)
    idx = {n: i for i, n in enumerate(LAYOUT)}
    out = list(p)
    for pair in PAIRED.values():
        a, b = idx[pair[0]], idx[pair[1]]
        out[a], out[b] = p[b], p[a]
    return out
