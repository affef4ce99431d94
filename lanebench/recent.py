"""The last few results of an expensive computation, for callers that ask again with the same inputs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

K = TypeVar("K")
V = TypeVar("V")


@dataclass
class Recent(Generic[K, V]):
    """Up to `size` (key, value) pairs, the oldest forgotten first; a key is matched by the caller's test
    (identity of arrays, equal numbers), so keys need not be hashable."""

    size: int
    _items: list[tuple[K, V]] = field(default_factory=list, init=False, repr=False)

    def find(self, same: Callable[[K], bool]) -> V | None:
        """The value kept for the first key `same` accepts, else None."""
        return next((value for key, value in self._items if same(key)), None)

    def keep(self, key: K, value: V) -> V:
        """Remember `value` for `key` (forgetting the oldest beyond `size`); returns `value`."""
        self._items = [*self._items[max(0, len(self._items) + 1 - self.size) :], (key, value)]
        return value
