"""bench/hop.py: the floor of one hop, a bare put echoed by another process through a real router."""

import math
import uuid

import pytest

from bench.hop import measure_hop

pytestmark = pytest.mark.integration


def test_every_ping_comes_back_and_the_hop_figures_are_ordered(zenoh_endpoint):
    hop = measure_hop(zenoh_endpoint, f"hop{uuid.uuid4().hex[:6]}", rate_hz=200.0, count=20)
    assert all(math.isfinite(v) for v in hop.values()), hop  # NaN: no ping came back
    assert 0 < hop["p50_ms"] <= hop["p99_ms"] <= hop["max_ms"]
