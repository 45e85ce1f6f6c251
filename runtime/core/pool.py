"""Objects a run has finished with, kept for the next run that needs one of the same kind.

The simulator's tick loops (runtime/sim/loop.py), the estimator's window arrays
(runtime/core/estimation.py) and the replanner's prebuilt calls and batches
(runtime/core/replanning.py) are built once and then handed from run to run: building them again
each run cost a level-2 run about a tenth of its time (docs/performance.md). Each user takes an
object when it starts and gives it back when it is done (or, through weakref.finalize, when it
goes), and writes every input it reads, so an object carries nothing from one user into the next.
"""
from __future__ import annotations

import weakref
from typing import Callable, Hashable, Optional


class Pool:
    """At most `keep` objects per kind. A kind is a key, within an owner (a model: held weakly, so its
    objects go with it) or within no owner."""

    def __init__(self, keep: int = 2):
        self.keep = int(keep)
        self._owned = weakref.WeakKeyDictionary()   # owner -> {key: [objects]}
        self._plain = {}                             # key -> [objects]

    def _kinds(self, owner) -> dict:
        return self._plain if owner is None else self._owned.setdefault(owner, {})

    def take(self, key: Hashable, build: Callable[[], object], owner=None,
             fits: Optional[Callable[[object], bool]] = None):
        """An object of this kind given back earlier (the last one, and only one that `fits`), else
        build()."""
        free = self._kinds(owner).get(key)
        while free:
            obj = free.pop()
            if fits is None or fits(obj):
                return obj
        return build()

    def give_back(self, key: Hashable, obj, owner=None) -> None:
        """obj's user is done with it: the next take() of its kind may have it."""
        free = self._kinds(owner).setdefault(key, [])
        if len(free) < self.keep and all(o is not obj for o in free):
            free.append(obj)

    def free(self, key: Hashable, owner=None) -> list:
        """The objects of this kind waiting (a copy: for the tests)."""
        return list(self._kinds(owner).get(key, ()))

    def clear(self, owner=None) -> None:
        """Forget every waiting object (of `owner`, or those of no owner)."""
        self._kinds(owner).clear()


__all__ = ["Pool"]
