"""Insertion-ordered caches of the last few cycles, kept by the nodes and the pure per-cycle units alike."""

from __future__ import annotations

from collections.abc import Hashable
from typing import TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")
CACHE = 16  # cycles of scenes / partitions / early outputs a node keeps


def remember(cache: dict[K, V], key: K, value: V, size: int = CACHE) -> None:
    """Insert, dropping the oldest entries beyond `size` (dicts keep insertion order)."""
    cache.pop(key, None)
    cache[key] = value
    while len(cache) > size:
        cache.pop(next(iter(cache)))
