"""The floor of the stage chain: the four FCP stages as relays that do everything a stage does but its work.

`measure_chain` starts one relay process per stage (`python -m bench.chain ENDPOINT NAMESPACE STAGE FILE`), each
a real `ServiceRuntime` on the router at `endpoint`: it takes the stage's input message as the stage does (Zenoh
callback → worker thread → decode and validation), and publishes the stage's output message, recorded from the
real pipeline (FILE), stamped for the input's cycle (`TypedPublisher.put`: header, encoding, put), with no core
and no message building in between. A recorded ObjectList is sent into the first relay `count` times at
`rate_hz` (the relays idle between frames as the stages do between cycles), and its LocalPath is awaited here:
the latency of each is what the distributed pipeline costs over the same five hops whatever its stages
compute. `fcp bench latency` runs it beside the services, after its window, in a namespace of its own.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from bench.harness import percentiles
from common import topics
from common.codec import decode, encode
from common.messages import (
    CorridorMsg,
    FrenetObstaclesMsg,
    Header,
    LocalPathMsg,
    ObjectListMsg,
    PartitionMsg,
)
from common.transport import ServiceRuntime, ZenohSettings, open_session
from common.usage import UsageError

ROOT = Path(__file__).resolve().parents[1]
WARMUP = 10  # frames left out of the figures (connections, routes and the relays' first decodes settle)
START_S = 30.0  # [s] for the relays to come up

StageMsg = ObjectListMsg | FrenetObstaclesMsg | PartitionMsg | CorridorMsg | LocalPathMsg
"""What a relay takes or sends: a stage's input or output."""
Key = Callable[[str], str]  # a topic of the vehicle namespace

#: Per stage: its input's key and model, its output's key and model (the pipeline's own keys).
RELAYS: dict[str, tuple[Key, type[StageMsg], Key, type[StageMsg]]] = {
    "perception_proc": (topics.objects, ObjectListMsg, topics.frenet_obstacles, FrenetObstaclesMsg),
    "decision": (topics.frenet_obstacles, FrenetObstaclesMsg, topics.partition, PartitionMsg),
    "bounds": (topics.partition, PartitionMsg, topics.corridor, CorridorMsg),
    "optimizer": (topics.corridor, CorridorMsg, topics.local_path, LocalPathMsg),
}


def measure_chain(endpoint: str, namespace: str, rate_hz: float, count: int, frame: bytes,
                  outputs: dict[str, bytes]) -> dict[str, float]:
    """Frame → LocalPath latency [ms] of `count` frames at `rate_hz` through the four relays: `frame` an encoded
    ObjectList, `outputs` each stage's recorded output (encoded), by stage name."""
    if set(outputs) != set(RELAYS):
        raise ValueError(f"need an output of every stage ({', '.join(RELAYS)}), got {', '.join(outputs) or 'none'}")
    template = decode(frame, ObjectListMsg)
    with tempfile.TemporaryDirectory(prefix="fcp-chain-") as tmp:
        relays = []
        try:
            for stage, payload in outputs.items():
                path = Path(tmp) / f"{stage}.msgpack"
                path.write_bytes(payload)
                relays.append(subprocess.Popen([sys.executable, "-m", "bench.chain", endpoint, namespace, stage,
                                                str(path)], cwd=ROOT, stdin=subprocess.PIPE,
                                               stdout=subprocess.PIPE, text=True))
            for relay in relays:
                if relay.stdout is None or relay.stdout.readline().strip() != "ready":
                    raise UsageError("a relay of the chain floor did not start")
            return _drive(endpoint, namespace, rate_hz, count, template)
        finally:
            for relay in relays:
                if relay.stdin is not None:
                    relay.stdin.close()  # a relay ends at EOF
            for relay in relays:
                try:
                    relay.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    relay.kill()
                    relay.wait()


def _drive(endpoint: str, namespace: str, rate_hz: float, count: int, template: ObjectListMsg) -> dict[str, float]:
    session = open_session(ZenohSettings(mode="client", connect=(endpoint,)))
    arrived: dict[int, int] = {}
    back = threading.Condition()

    def on_path(sample: zenoh.Sample) -> None:
        t = time.time_ns()
        cycle = decode(sample.payload.to_bytes(), LocalPathMsg).header.cycle
        with back:
            arrived[cycle] = t
            back.notify_all()

    def came(cycle: int) -> Callable[[], bool]:
        """`back`'s predicate: the path of `cycle` has arrived."""
        return lambda: cycle in arrived

    try:
        sub = session.declare_subscriber(topics.local_path(namespace), on_path)
        pub = session.declare_publisher(topics.objects(namespace))
        # the relays' subscriptions reach the router only some time after they say ready: until a frame comes
        # through, send one every 100 ms
        deadline = time.monotonic() + START_S
        cycle = 0
        while True:
            cycle += 1
            pub.put(encode(_framed(template, cycle)))
            with back:
                if back.wait_for(came(cycle), timeout=0.1):
                    break
            if time.monotonic() > deadline:
                raise UsageError(f"no frame came through the chain floor's relays within {START_S:.0f} s")
        sent: dict[int, int] = {}
        for i in range(count + WARMUP):
            cycle += 1
            msg = _framed(template, cycle)
            if i >= WARMUP:
                sent[cycle] = msg.header.stamp_ns
            pub.put(encode(msg))
            with back:
                back.wait_for(came(cycle), timeout=1.0)
            time.sleep(1.0 / rate_hz)
        sub.undeclare()
        pub.undeclare()
        with back:
            ms = [(arrived[c] - t) / 1e6 for c, t in sent.items() if c in arrived]
        return {**percentiles(ms), "lost": len(sent) - len(ms)}
    finally:
        session.close()


def _framed(template: ObjectListMsg, cycle: int) -> ObjectListMsg:
    header = template.header.model_copy(update={"cycle": cycle, "stamp_ns": time.time_ns(), "frame_ns": 0})
    return template.model_copy(update={"header": header})


def relay_main(endpoint: str, namespace: str, stage: str, output: Path) -> int:
    """A relay: every input of `stage` answered with its recorded output, stamped for the input's cycle; end at
    EOF on stdin."""
    in_key, in_model, out_key, out_model = RELAYS[stage]
    out = decode(output.read_bytes(), out_model)
    settings = ZenohSettings(mode="client", connect=(endpoint,), namespace=namespace)
    with ServiceRuntime(f"chain-{stage}", settings) as rt:
        pub = rt.publisher(out_key(namespace), out_model)

        def relay(msg: StageMsg) -> None:
            h = msg.header
            pub.put(out.model_copy(update={"header": Header.for_cycle(h.cycle, h.frame_ns or h.stamp_ns)}))

        rt.subscribe_latest(in_key(namespace), in_model, relay)
        rt.start()
        print("ready", flush=True)
        sys.stdin.read()
    return 0


if __name__ == "__main__":
    sys.exit(relay_main(sys.argv[1], sys.argv[2], sys.argv[3], Path(sys.argv[4])))
