"""common/caches.py: the last few cycles kept, oldest dropped first."""

from __future__ import annotations

from common.caches import CACHE, remember


def test_remember_keeps_the_newest_entries_and_moves_a_repeated_key_to_the_end():
    cache: dict[int, str] = {}
    for cycle in range(5):
        remember(cache, cycle, f"scene {cycle}", size=3)
    assert list(cache) == [2, 3, 4]
    remember(cache, 2, "scene 2 again", size=3)  # re-inserted: now the newest, 3 is the oldest
    remember(cache, 5, "scene 5", size=3)
    assert cache == {4: "scene 4", 2: "scene 2 again", 5: "scene 5"}


def test_the_default_size_is_a_nodes_cache():
    cache: dict[int, int] = {}
    for cycle in range(CACHE + 4):
        remember(cache, cycle, cycle)
    assert list(cache) == list(range(4, CACHE + 4))
