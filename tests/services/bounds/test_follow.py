"""GovernorFollower: the highest (epoch, governor) is followed; lower ranks only after expiry."""

from hypothesis import given
from hypothesis import strategies as st

from services.bounds.follow import GovernorFollower, Verdict

OFFERS = st.lists(st.tuples(st.integers(1, 4), st.sampled_from("abc"), st.floats(0.0, 0.02)), max_size=40)


@given(offers=OFFERS)
def test_followed_rank_never_decreases_without_expiry_and_lower_ranks_are_ignored(offers):
    f = GovernorFollower(timeout=1.0)
    now = 0.0
    for i, (epoch, gov, dt) in enumerate(offers):  # 40 × 0.02 s < timeout: the active governor never expires
        now += dt
        before = f.active
        verdict = f.offer(epoch, gov, now)
        if before is None or (epoch, gov) > before:
            assert verdict is Verdict.SWITCH and f.active == (epoch, gov)
        elif (epoch, gov) == before:
            assert verdict is Verdict.FOLLOW and f.last_seen == now
        else:
            assert verdict is Verdict.IGNORE and f.active == before
        assert f.active == max((e, g) for e, g, _ in offers[: i + 1])


def test_expired_governor_is_replaced_by_any_rank():
    f = GovernorFollower(timeout=1.0)
    assert f.offer(5, "old", 0.0) is Verdict.SWITCH
    assert f.offer(1, "new", 0.9) is Verdict.IGNORE and not f.expired(0.9)
    assert f.expired(1.01) and f.silent_for(1.01) > 1.0
    assert f.offer(1, "new", 1.01) is Verdict.SWITCH and f.follows(1, "new") and not f.follows(5, "old")
    assert f.offer(5, "old", 1.02) is Verdict.SWITCH  # a higher rank still takes over
