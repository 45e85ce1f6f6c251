"""Stance modes and impact events (docs/conventions.md): mode L has the left foot on the ground; the
impact LR ends it (the right foot lands, right stance follows), RL the other way."""
from __future__ import annotations

import enum


class Mode(str, enum.Enum):
    """A stance mode. A str enum: `Mode.L == "L"`, and numpy arrays of modes stay arrays of "L"/"R"."""

    L = "L"
    R = "R"

    @property
    def leg(self) -> int:
        """The stance leg's row in feet arrays (0 left, 1 right)."""
        return 0 if self is Mode.L else 1

    @property
    def other(self) -> "Mode":
        return Mode.R if self is Mode.L else Mode.L

    @property
    def event(self) -> str:
        """The impact that ends this stance: 'LR' or 'RL'."""
        return self.value + self.other.value

    def __str__(self) -> str:
        return self.value

    @classmethod
    def of(cls, value, name: str = "mode") -> "Mode":
        """A Mode from 'L'/'R' (or a Mode); ValueError naming the bad value otherwise."""
        m = _OF.get(value) if type(value) in (cls, str) else None   # without the enum's call machinery
        if m is not None:
            return m
        try:
            return cls(value)
        except ValueError:
            raise ValueError(f"{name} must be 'L' or 'R', got {value!r}") from None


_OF = {"L": Mode.L, "R": Mode.R}   # a Mode hashes and compares as its value


def stance_legs(modes):
    """Per row, the stance leg index of an array of modes (0 left, 1 right)."""
    import numpy as np
    return np.where(np.asarray(modes) == Mode.L.value, Mode.L.leg, Mode.R.leg)
