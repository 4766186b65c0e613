"""GovernorFollower: which governor's partition builds each cycle's corridor, hand-overs included.

The interleaving tests drive the bounds side (this follower) and the governor side
(`Governorship`) together, cycle by cycle, with the clock passed in: every scene must get exactly
one corridor, built from a partition of one governor, and the ranks must never go back.
"""

from dataclasses import dataclass, field

from hypothesis import given
from hypothesis import strategies as st

from services.bounds.follow import GovernorFollower, Serve, Verdict
from services.decision.handover import Governorship

OFFERS = st.lists(st.tuples(st.integers(1, 4), st.sampled_from("abc"), st.floats(0.0, 0.02)), max_size=40)
DT = 0.05  # [s] perception period (20 Hz)


@given(offers=OFFERS)
def test_followed_rank_never_decreases_without_expiry_and_lower_ranks_are_ignored(offers):
    f = GovernorFollower(timeout=1.0)
    now = 0.0
    for i, (epoch, gov, dt) in enumerate(offers):  # 40 × 0.02 s < timeout: the active governor never expires
        now += dt
        before = f.active
        verdict = f.offer(epoch, gov, i, now)
        if before is None or (epoch, gov) > before:
            assert verdict is Verdict.SWITCH and f.active == (epoch, gov)
        elif (epoch, gov) == before:
            assert verdict is Verdict.FOLLOW and f.last_seen == now
        else:
            assert verdict in (Verdict.IGNORE, Verdict.PREVIOUS) and f.active == before
        assert f.active == max((e, g) for e, g, _ in offers[: i + 1])


def test_expired_governor_is_replaced_by_any_rank():
    f = GovernorFollower(timeout=1.0)
    assert f.offer(5, "old", 1, 0.0) is Verdict.SWITCH
    assert f.offer(1, "new", 2, 0.9) is Verdict.IGNORE and not f.expired(0.9)
    assert f.expired(1.01) and f.silent_for(1.01) > 1.0
    assert f.offer(1, "new", 3, 1.01) is Verdict.SWITCH and f.follows(1, "new", 3) and not f.follows(5, "old", 3)
    assert f.offer(5, "old", 4, 1.02) is Verdict.SWITCH  # a higher rank still takes over


def test_old_partitions_still_serve_the_cycles_before_the_switch():
    f: GovernorFollower[str] = GovernorFollower(timeout=1.0)
    for c in (1, 2, 3):
        f.on_scene(c, 0.0)
    assert f.on_partition(1, "old", 1, "o1", 0.0)[1] == [Serve(1, (1, "old"), "o1")]
    # the new governor's partition of cycle 3 overtakes the old one's of cycle 2
    verdict, serves = f.on_partition(2, "new", 3, "n3", 0.01)
    assert verdict is Verdict.SWITCH and serves == [Serve(3, (2, "new"), "n3")]
    verdict, serves = f.on_partition(1, "old", 2, "o2", 0.02)
    assert verdict is Verdict.PREVIOUS and serves == [Serve(2, (1, "old"), "o2")]
    assert f.on_partition(1, "old", 3, "o3", 0.03) == (Verdict.IGNORE, [])


def test_a_slower_new_governor_takes_over_after_the_newest_served_cycle():
    f: GovernorFollower[str] = GovernorFollower(timeout=1.0)
    for c in (1, 2):
        f.on_scene(c, 0.0)
        f.on_partition(1, "old", c, f"o{c}", 0.0)
    verdict, serves = f.on_partition(2, "new", 1, "n1", 0.01)  # cycle 1 is served already
    assert verdict is Verdict.SWITCH and serves == [] and f.eras[-1] == (3, (2, "new"))
    assert f.on_partition(1, "old", 3, "o3", 0.02) == (Verdict.IGNORE, [])
    f.on_scene(3, 0.03)
    assert f.on_partition(2, "new", 3, "n3", 0.04)[1] == [Serve(3, (2, "new"), "n3")]


@dataclass
class Governor:
    """A governor process: decides the scenes it receives, `lag` cycles after they arrive."""

    gov: Governorship
    lag: int = 0
    alive: bool = True
    queue: list[int] = field(default_factory=list)  # scene cycles waiting to be decided

    def decide(self, cycle: int) -> list[tuple[int, str, int]]:
        """Scenes due by `cycle`: the partitions it publishes (epoch, instance, cycle)."""
        out = []
        while self.alive and self.queue and self.queue[0] <= cycle - self.lag:
            c = self.queue.pop(0)
            if self.gov.publishes(c):
                out.append((self.gov.epoch, self.gov.instance, c))
        return out


def drive(governors: dict[str, Governor], events: dict[int, list], cycles: int = 60) -> dict[int, Serve]:
    """Run `cycles` perception cycles; `events[c]` are callables run at cycle c (a join, a kill)."""
    f: GovernorFollower[tuple[int, str, int]] = GovernorFollower(timeout=1.0)
    corridors: dict[int, list[Serve]] = {}

    def publish(serves):
        for s in serves:
            corridors.setdefault(s.cycle, []).append(s)
            for g in governors.values():  # every governor watches the corridors
                if g.alive and s.rank is not None and not s.closed:
                    g.gov.saw_corridor(s.rank[0], s.rank[1], s.cycle)

    for c in range(1, cycles + 1):
        now = c * DT
        for event in events.get(c, ()):
            event()
        for g in governors.values():
            g.queue.append(c)
        publish(f.on_scene(c, now))
        for g in list(governors.values()):
            for epoch, instance, pc in g.decide(c):
                for other in governors.values():
                    other.gov.saw_partition(epoch, instance)
                publish(f.on_partition(epoch, instance, pc, (epoch, instance, pc), now)[1])
    for c in range(2, cycles - 2):
        assert len(corridors.get(c, [])) == 1, f"cycle {c}: {corridors.get(c)}"
        assert not corridors[c][0].closed
    ranks = [corridors[c][0].rank for c in sorted(corridors)]
    assert ranks == sorted(ranks), "the corridors' governors went back"
    return {c: s[0] for c, s in corridors.items()}


def _join(governors: dict[str, Governor], name: str, lag: int = 0):
    def join():
        g = Governorship(name)
        for other in governors.values():
            g.saw_epoch(other.gov.epoch)
        g.take_over()
        governors[name] = Governor(g, lag=lag)
    return join


def _start(name: str) -> dict[str, Governor]:
    g = Governorship(name)
    g.take_over()
    return {name: Governor(g)}


def test_hand_over_to_a_new_governor_misses_no_cycle():
    governors = _start("a")
    out = drive(governors, {20: [_join(governors, "b")]})
    assert out[10].rank == (1, "a") and out[40].rank == (2, "b")
    assert not governors["a"].gov.active and governors["a"].gov.until is not None


def test_hand_over_to_a_slow_new_governor_misses_no_cycle():
    governors = _start("a")
    out = drive(governors, {20: [_join(governors, "b", lag=3)]})
    # later than `late` scenes: its cycles are held on its newest partition, never on the old governor's
    assert out[50].rank == (2, "b") and out[50].partition_cycle == 48


def test_old_governor_killed_mid_swap_misses_no_cycle():
    governors = _start("a")

    def kill():
        governors["a"].alive = False

    out = drive(governors, {20: [_join(governors, "b", lag=2)], 21: [kill]})
    assert out[50].rank == (2, "b")


def test_two_overlapping_swaps_miss_no_cycle():
    governors = _start("a")
    out = drive(governors, {20: [_join(governors, "b", lag=2)], 21: [_join(governors, "c", lag=1)]})
    assert out[50].rank == (3, "c")
    assert not governors["a"].gov.active and not governors["b"].gov.active
