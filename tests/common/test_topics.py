"""Key expressions (common/topics.py): the design table, liveliness keys, chunks that are refused."""

from __future__ import annotations

import pytest
import zenoh

from common import topics


def test_keys_follow_the_design_table():
    assert topics.reference() == "fcp/ego/route/reference"
    assert topics.vehicle_state() == "fcp/ego/vehicle/state"
    assert topics.objects() == "fcp/ego/perception/objects"
    assert topics.frenet_obstacles() == "fcp/ego/frenet/obstacles"
    assert topics.partition() == "fcp/ego/decision/partition"
    assert topics.corridor() == "fcp/ego/corridor"
    assert topics.local_path("car2") == "fcp/car2/path/local"
    assert topics.command() == "fcp/ego/control/command"
    assert topics.diag("ego", "bounds") == "fcp/ego/diag/bounds"
    assert topics.admin("ego", "decision", "policy") == "fcp/ego/admin/decision/policy"
    assert topics.alive("ego", "optimizer", "host-12") == "fcp/ego/alive/optimizer/host-12"
    assert topics.all_fcp == topics.ALL_FCP == "fcp/**"
    assert topics.alive_all() == "fcp/ego/alive/**"
    for k in [topics.channel("ego", c) for c in topics.Channel] + [topics.diag_all(), topics.admin_all(), topics.alive_all()]:
        zenoh.KeyExpr(k)  # valid key expressions
        assert zenoh.KeyExpr(topics.all_fcp).includes(zenoh.KeyExpr(k))


def test_alive_keys_parse_and_bad_chunks_are_refused():
    a = topics.parse_alive(topics.alive("car2", "decision", "vm-7.1"))
    assert (a.namespace, a.service, a.instance) == ("car2", "decision", "vm-7.1")
    for bad in ["fcp/ego/alive/decision", "fcp/ego/diag/decision/x", "x/ego/alive/a/b", "fcp/ego/alive/a/*"]:
        with pytest.raises(ValueError):
            topics.parse_alive(bad)
    for bad in ["", "a/b", "*", "**", "a b", "$x", "@x"]:
        with pytest.raises(ValueError):
            topics.alive("ego", bad, "i")
    assert topics.sanitize_chunk("my host/1") == "my-host-1"
    assert topics.parse_channel("fcp/car2/path/local") == topics.ChannelKey("car2", topics.Channel.LOCAL_PATH)
    assert topics.parse_channel("fcp/car2/diag/x") is None
