"""services/decision/handover.py: joining, the role notes, and one governor instance (pure, no Zenoh)."""

from __future__ import annotations

import pytest

from common.model import EgoFrenet, FrenetScene, Grid, RoadLimits
from common.scenario import Vehicle
from services.decision.config import DecisionConfig
from services.decision.core import UnknownPolicyError
from services.decision.handover import Governor, Governorship, Joined, Peer, Role

CAR = Vehicle()


def empty_scene() -> FrenetScene:
    return FrenetScene(ego=EgoFrenet(s=0.0, d=0.0, phi=0.0, speed=5.0), road=RoadLimits(right=-2.5, left=5.25),
                       grid=Grid(s0=0.0, ds=1.0, n=50), static=(), dynamic=())


@pytest.mark.parametrize(("state", "peer"), [
    ({"instance": "a", "epoch": 3, "role": "active"}, Peer("a", 3, "active")),
    ({"instance": "a"}, Peer("a", 0, "")),
    ({"instance": "", "epoch": 1}, None),
    ({"epoch": 1, "role": "active"}, None),
    ({"instance": "a", "epoch": "3"}, None),
    ({"instance": "a", "epoch": True}, None),
    ({"instance": 7, "epoch": 1}, None),
])
def test_peer_parses_a_state_reply_or_refuses_it(state, peer):
    assert Peer.parse(state) == peer


def test_others_skips_itself_and_replies_that_are_no_state():
    states = [{"instance": "me", "epoch": 9}, {"instance": "b", "epoch": 2, "role": "standby"}, {"oops": 1}]
    assert Peer.others(states, "me") == [Peer("b", 2, "standby")]


def test_joined_takes_over_above_every_epoch_a_peer_reported():
    ship = Governorship("c")
    assert ship.notes() == ["joining: learning the epoch in use"]
    assert ship.joined([Peer("a", 4, "standby"), Peer("b", 2, "active")], standby=False) is Joined.TAKE_OVER
    assert ship.role is Role.JOINING  # the caller takes over
    assert ship.take_over() == 5 and ship.notes() == []


def test_joined_as_standby_only_when_asked_and_an_active_governor_answered():
    alone = Governorship("c")
    assert alone.joined([Peer("a", 4, "standby")], standby=True) is Joined.TAKE_OVER
    ship = Governorship("c")
    assert ship.joined([Peer("b", 2, "active")], standby=True) is Joined.STANDBY
    assert ship.role is Role.STANDBY and ship.leader is not None and ship.leader.governor == "b"
    assert ship.notes() == ["standby: b governs at epoch 2"]
    # once no longer joining (it took over on a lost token meanwhile), a late join changes nothing
    ship.take_over()
    assert ship.joined([Peer("x", 1, "active")], standby=True) is Joined.NOTHING and ship.role is Role.ACTIVE


def test_governor_decides_only_with_the_vehicle_and_while_it_governs():
    gov = Governor("g1", "cost")
    assert gov.notes() == ["waiting for vehicle params", "joining: learning the epoch in use"]
    assert gov.decide(empty_scene(), 0.0, 1) is None  # no vehicle params yet
    gov.configure(DecisionConfig(), CAR)
    assert gov.shown_config is not None and gov.shown_config.policy == "cost"
    assert gov.decide(empty_scene(), 0.0, 1) is None  # still joining
    event = gov.joined([])
    assert event is not None and event.event == "take_over" and event.detail["epoch"] == "1"
    assert "epoch 1" in event.log and gov.notes() == []
    partition = gov.decide(empty_scene(), 0.0, 2)
    assert partition is not None and partition.lower == partition.upper == () and partition.policy == "cost"


def test_governor_steps_down_to_a_higher_corridor_and_fails_over_when_its_token_goes():
    gov = Governor("g1", "cost")
    gov.configure(DecisionConfig(), CAR)
    gov.joined([])
    assert gov.saw_corridor(1, "g1", 5) is None  # its own corridor
    event = gov.saw_corridor(2, "g2", 7)
    assert event is not None and (event.event, event.cycle, event.detail["successor"]) == ("handed_over", 7, "g2")
    assert gov.decide(empty_scene(), 0.0, 6) is not None and gov.decide(empty_scene(), 0.0, 7) is None
    assert gov.lost("other") is None
    event = gov.lost("g2")
    assert event is not None and event.event == "take_over" and event.detail["epoch"] == "3"
    assert event.detail["previous"] == ""  # `lost` forgets the leader before the take-over (as the node always did)


def test_policy_switch_keeps_the_sides_and_an_unknown_name_changes_nothing():
    gov = Governor("g1", "cost")
    with pytest.raises(UnknownPolicyError):
        gov.switch("greedy")
    event = gov.switch("risk")  # before the vehicle params: checked, used once they come
    assert (event.event, event.detail["old"], event.detail["new"], event.detail["policy"]) == \
        ("policy", "cost", "risk", "risk")
    gov.configure(DecisionConfig(), CAR)
    assert gov.keeper is not None and gov.keeper.policy.name == "risk"
    keeper = gov.keeper
    gov.switch("hysteresis")
    assert gov.keeper is keeper and keeper.policy.name == "hysteresis"
    assert gov.shown_config is not None and gov.shown_config.policy == "hysteresis"
    with pytest.raises(UnknownPolicyError):
        gov.switch("nope")
    assert gov.policy_name == "hysteresis"


def test_shutdown_names_an_instance_and_refuses_the_active_governor_without_force():
    gov = Governor("g1", "cost")
    with pytest.raises(ValueError, match="name the instance"):
        gov.shutdown("", force=False)
    assert gov.shutdown("g2", force=False) is None
    gov.joined([])
    with pytest.raises(RuntimeError, match="active governor"):
        gov.shutdown("g1", force=False)
    event = gov.shutdown("g1", force=True)
    assert event is not None and event.detail["role"] == "active"
    assert gov.state() == {"instance": "g1", "policy": "cost", "epoch": 1, "role": "active"}


def test_under_the_sim_clock_a_higher_take_over_makes_the_active_governor_step_down_after_its_last_cycle():
    old = Governor("a", "cost")
    old.configure(DecisionConfig(), CAR)
    old.joined([])
    for cycle in range(5):
        assert old.decide(empty_scene(), 0.1 * cycle, cycle) is not None
    assert old.ready and old.saw_take_over(1, "a") is None  # its own announcement
    assert old.saw_take_over(0, "b") is None and old.ship.active  # a lower rank changes nothing
    event = old.saw_take_over(2, "b")
    assert event is not None and event.event == "handed_over" and event.cycle == 5
    assert event.detail["successor"] == "b" and event.detail["successor_epoch"] == "2"
    assert old.ship.role is Role.STANDBY and not old.ready
    assert old.decide(empty_scene(), 0.5, 5) is None  # cycle 5 on is the successor's: none of its scenes in flight
    assert old.saw_take_over(3, "c") is None  # stepped down once


def test_a_governor_is_ready_only_configured_and_governing():
    gov = Governor("a", "cost")
    assert not gov.ready
    gov.joined([])
    assert not gov.ready  # governs, but cannot decide before the vehicle params
    gov.configure(DecisionConfig(), CAR)
    assert gov.ready
