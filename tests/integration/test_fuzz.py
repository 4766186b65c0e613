"""Malformed and stale payloads on every fcp data key against the running services (hypothesis-driven).

The whole pipeline runs paper_comparative over Zenoh; payloads are random bytes, msgpack of the wrong
types, real messages with a field missing, NaN/inf, wrong-typed, huge or mismatched arrays, and real
messages repeated (duplicate seq) or restamped far in the past or future. Every one must be refused by
every subscriber — rejected (counted in its Diagnostics) or superseded before decoding (counted in
`dropped`, latest-value inputs) — no process may die (pids unchanged), no handler may raise, and no
stage may publish anything that fails validation (NaN included): every output is decoded.

`FCP_FUZZ_EXAMPLES` sets the examples per key (default 300, 2000 with `FCP_SLOW=1`; e.g. 20000 for a long run).
"""

from __future__ import annotations

import hashlib
import os
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common import topics
from common.codec import ENCODING, DecodeError, decode
from common.messages import message_for_key
from common.transport import ZenohSettings, open_session, query_status
from launch.supervisor import PIPELINE, ServiceSpec, Supervisor

ROOT = Path(__file__).parents[2]
NS = "fuzz"
EXAMPLES = int(os.environ.get("FCP_FUZZ_EXAMPLES", "2000" if os.environ.get("FCP_SLOW") == "1" else "300"))
KEYS = [topics.channel(NS, ch) for ch in topics.Channel]
HOUR_NS = 3600 * 10**9


def free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Watch:
    """Decodes every sample on the data keys; remembers one real message per key and any bad output."""

    def __init__(self, session: zenoh.Session):
        self.lock = threading.Lock()
        self.sent: set[bytes] = set()  # digests of our own payloads
        self.base: dict[str, dict] = {}
        self.base_t: dict[str, float] = {}
        self.bad: list[str] = []
        self.outputs = 0
        self.sub = session.declare_subscriber(f"fcp/{NS}/**", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        model = message_for_key(key)
        if model is None or "/diag/" in key:
            return
        data = sample.payload.to_bytes()
        try:
            decode(data, model)
        except DecodeError as err:
            with self.lock:
                if hashlib.blake2b(data, digest_size=16).digest() not in self.sent:
                    self.bad.append(f"{key}: {err}")
            return
        with self.lock:
            if hashlib.blake2b(data, digest_size=16).digest() in self.sent:
                return
            self.outputs += 1
            if key not in self.base:
                self.base[key] = msgpack.unpackb(data, raw=False)
                self.base_t[key] = time.monotonic()


@pytest.fixture(scope="module")
def system():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # the wall clock: the drive runs on whatever the fuzz does to its inputs, all through the test
    bridge = ["--bridge", "sim", "--clock", "wall", "--scenario", str(ROOT / "scenarios" / "paper_comparative.json")]
    specs = [ServiceSpec(n, bridge if n == "vehicle_bridge" else []) for n in PIPELINE]
    with Supervisor(specs, endpoint=endpoint, namespace=NS) as sup:
        session = open_session(ZenohSettings(mode="client", connect=(endpoint,), namespace=NS))
        watch = Watch(session)
        try:
            assert sup.wait_alive(timeout=60.0), "services did not come up"
            deadline = time.monotonic() + 60.0
            while len(watch.base) < len(KEYS):  # the loop runs: one real message of every key
                assert time.monotonic() < deadline, f"no traffic on {set(KEYS) - set(watch.base)}"
                time.sleep(0.05)
            # a real message repeated now is older than the newest on its key by more than the skew
            time.sleep(max(0.0, 5.5 - (time.monotonic() - min(watch.base_t.values()))))
            yield sup, session, watch
        finally:
            watch.sub.undeclare()
            session.close()


# -- payloads ------------------------------------------------------------------------------
scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(allow_nan=True),
                    st.text(max_size=20), st.binary(max_size=40))
json_like = st.recursive(scalars, lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=8),
                                                                                             kids, max_size=5),
                         max_leaves=20)
bad_floats = st.sampled_from([float("nan"), float("inf"), -float("inf")])


def _paths(d, prefix=()):
    """Every (path, value) inside a message dict (lists by index)."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield prefix + (k,), v
            yield from _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d[:3]):
            yield prefix + (i,), v
            yield from _paths(v, prefix + (i,))


def _set(d, path, value):
    import copy

    out = copy.deepcopy(d)
    node = out
    for p in path[:-1]:
        node = node[p]
    if value is _DELETE:
        if isinstance(node, dict):
            del node[path[-1]]
        else:
            node.pop(path[-1])
    else:
        node[path[-1]] = value
    return out


_DELETE = object()


@st.composite
def mutated(draw, base: dict) -> bytes:
    """A real message broken one way."""
    paths = list(_paths(base))
    path, value = draw(st.sampled_from(paths))
    how = draw(st.sampled_from(["missing", "nan", "wrong_type", "array", "stamp", "duplicate"]))
    if how == "missing":
        msg = _set(base, path, _DELETE)
    elif how == "nan":
        floats = [(p, v) for p, v in paths if isinstance(v, float)]
        if floats:
            path = draw(st.sampled_from(floats))[0]
            msg = _set(base, path, draw(bad_floats))
        else:
            arrays = [(p, v) for p, v in paths if isinstance(v, bytes) and len(v) >= 8 and len(v) % 8 == 0]
            if not arrays:
                return msgpack.packb(float("nan"))
            path, v = draw(st.sampled_from(arrays))
            msg = _set(base, path, bytes(v[:-8]) + b"\x00\x00\x00\x00\x00\x00\xf8\x7f")  # last float64 → NaN
    elif how == "wrong_type":
        new = draw(json_like.filter(lambda x: type(x) is not type(value)))
        msg = _set(base, path, new)
    elif how == "array":
        arrays = [(p, v) for p, v in paths if isinstance(v, bytes)]
        if not arrays:
            return msgpack.packb(base) + b"\x00"  # trailing bytes
        path, v = draw(st.sampled_from(arrays))
        size = draw(st.sampled_from([0, 7, len(v) + 8, len(v) * 3 + 4, 800_000 if draw(st.integers(0, 50)) == 0
                                     else 16]))
        msg = _set(base, path, draw(st.binary(min_size=min(size, 64), max_size=min(size, 64))) * max(1, size // 64))
    elif how == "stamp":
        offset = draw(st.integers(HOUR_NS, 2**62))  # bounds fixed: hypothesis replays draws
        now = time.time_ns()
        stamp = max(now - offset, 0) if draw(st.booleans()) else min(now + offset, 2**63 - 1)
        msg = _set(base, ("header", "stamp_ns"), stamp)
        msg = _set(msg, ("header", "seq"), draw(st.integers(0, 2**40)))
    else:  # an exact repeat of a message every subscriber has already handled
        msg = base
    return msgpack.packb(msg, use_bin_type=True)


def payloads(key: str, base: dict):
    return st.one_of(
        st.binary(max_size=300),
        json_like.map(lambda v: msgpack.packb(v, use_bin_type=True)),
        st.dictionaries(st.sampled_from(sorted(base)), json_like, max_size=len(base)).map(
            lambda d: msgpack.packb(d, use_bin_type=True)),
        mutated(base), mutated(base), mutated(base),
    )


def _status(session) -> dict[str, object]:
    """Every service's status; asked again (up to 30 s) while one has not answered: a loaded machine."""
    deadline = time.monotonic() + 30.0
    while True:
        got = {d.service: d for d in query_status(session, NS, timeout=2.0)}
        if set(got) >= set(PIPELINE) or time.monotonic() > deadline:
            return got


@pytest.mark.integration
def test_fuzz_every_key_no_crash_every_payload_refused_no_invalid_output(system):
    sup, session, watch = system
    pids = sup.pids()
    before = _status(session)
    assert set(before) == set(PIPELINE)
    encoding = zenoh.Encoding(ENCODING)
    sent: dict[str, int] = {k: 0 for k in KEYS}
    t0 = time.monotonic()

    def fuzzer(key: str):
        @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        @given(payload=payloads(key, watch.base[key]))
        def fuzz(payload: bytes) -> None:
            with watch.lock:
                watch.sent.add(hashlib.blake2b(payload, digest_size=16).digest())
            session.put(key, payload, encoding=encoding)
            sent[key] += 1

        return fuzz

    for key in KEYS:
        fuzzer(key)()
    fuzz_s = time.monotonic() - t0

    # every subscriber of a key refused every payload sent on it (counters settle within a diag period)
    subscribers = {k: [n for n, d in before.items() if k in d.rejected_by_key] for k in KEYS}
    assert all(subscribers[k] for k in KEYS if not k.endswith("route/reference")), subscribers

    def refused() -> dict[tuple[str, str], tuple[int, int]]:
        now = _status(session)
        return {(n, k): (now[n].rejected_by_key[k] - before[n].rejected_by_key[k]
                         + now[n].dropped_by_key.get(k, 0) - before[n].dropped_by_key.get(k, 0),
                         now[n].rejected_by_key[k] - before[n].rejected_by_key[k])
                for k in KEYS for n in subscribers[k] if n in now}

    deadline = time.monotonic() + 20.0
    while True:
        counts = refused()
        short = {nk: c for nk, c in counts.items() if c[0] < sent[nk[1]]}
        if not short or time.monotonic() > deadline:
            break
        time.sleep(0.3)
    assert not short, f"payloads not refused (refused, rejected) vs sent {sent}: {short}"
    assert all(rej > 0 for _, rej in counts.values()), counts  # decoded and rejected, not only superseded

    after = _status(session)
    assert sup.pids() == pids and all(r == 0 for r in sup.restarts().values()), "a service died"
    assert set(after) == set(PIPELINE)
    for name in PIPELINE:
        assert after[name].errors == before[name].errors, f"{name} handler raised"
    assert not watch.bad, watch.bad[:5]  # every output of every stage validated: finite, well formed
    outputs = watch.outputs
    deadline = time.monotonic() + 10.0
    while watch.outputs < outputs + 20:  # and the stages still serve
        assert time.monotonic() < deadline, "the pipeline stopped publishing after the fuzz"
        time.sleep(0.05)
    print(f"fuzz: {sum(sent.values())} payloads on {len(KEYS)} keys in {fuzz_s:.1f} s")
