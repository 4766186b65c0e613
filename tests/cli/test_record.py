"""`fcp record` and `fcp run --record`: every published message is in the log (10 Hz and 50 Hz cycles)."""

import json
import os
import signal
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import msgpack
import pytest
from mcap.reader import make_reader

from common import topics
from common.codec import decode
from common.messages import CommandMsg, Header, message_for_key
from common.transport import ServiceRuntime, ZenohSettings, list_alive, query_admin
from services.recorder.log import read_log, run_metadata
from services.recorder.summary import recorded_counts

ROOT = Path(__file__).parents[2]
sys.path.insert(0, str(ROOT / "tests" / "services" / "recorder"))
from schema_reader import plain, read_payload

STAGES = ("perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge")

pytestmark = pytest.mark.integration


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_fcp_record_records_until_sigint(zenoh_endpoint, wait_for, tmp_path):
    ns = f"t{uuid.uuid4().hex[:8]}"
    out = tmp_path / "rec.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "record", str(out), "--connect", zenoh_endpoint,
                             "--namespace", ns], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with ServiceRuntime("tester", ZenohSettings(mode="client", connect=(zenoh_endpoint,), namespace=ns)) as rt:
            wait_for(lambda: any(a.service == "recorder" for a in list_alive(rt.session, ns, timeout=0.5)),
                     timeout=60.0, what="the recorder's liveliness")
            pub = rt.publisher(topics.command(ns), CommandMsg)
            for i in range(50):
                pub.put(CommandMsg(header=Header.for_cycle(i), speed=0.0, accel=0.0, steer=0.0, stop=True,
                                   reason="test", path_cycle=None))

            def recorded() -> int:  # the recorder answers what it has; all 50 before it is stopped
                for r in query_admin(rt.session, topics.admin(ns, "recorder", "recorded")):
                    if r.ok is not None:
                        return json.loads(r.ok.payload.to_bytes())["recorded"].get(topics.command(ns), 0)
                return 0

            wait_for(lambda: recorded() == 50, timeout=12.0, what="50 commands recorded")
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert f"to {out}" in stdout
    log = read_log(out)
    assert log.complete and len(log.on(topics.command(ns))) == 50


def test_fcp_record_rejects_a_missing_folder(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "cli.main", "record", str(tmp_path / "no" / "L.mcap")],
                          cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "does not exist" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_run_record_has_every_published_message_at_10_hz(recorded_run, recorded_all_published):
    _check_recorded(recorded_run.log, recorded_run.report, recorded_run.rate_hz, recorded_run.goal_s,
                    recorded_all_published)


def test_every_fcp_channel_of_a_run_decodes_from_the_files_schemas_alone(recorded_run):
    """A reader with only the file (mcap, msgpack, numpy and each channel's schema: element type, byte order and
    shape of every array) gets every message of every fcp/* channel exactly as the codec decodes it."""
    counts: dict[str, int] = {}
    with open(recorded_run.log, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if not channel.topic.startswith("fcp/"):
                continue
            assert channel.message_encoding == "msgpack" and schema.encoding == "jsonschema", channel.topic
            got = read_payload(message.data, json.loads(schema.data))
            assert plain(got) == decode(message.data, message_for_key(channel.topic)).model_dump(mode="json")
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    planned = [topics.reference("ego"), topics.objects("ego"), topics.frenet_obstacles("ego"),
               topics.corridor("ego"), topics.local_path("ego")]
    assert all(counts.get(k, 0) > 0 for k in planned), counts


def test_run_record_has_every_published_message_at_50_hz(tmp_path, recorded_all_published):
    rate_hz, goal_s = 50.0, 50.0
    scenario = json.loads((ROOT / "scenarios" / "paper_comparative.json").read_text())
    scenario["perception"]["rate_hz"] = rate_hz
    scenario["goal"]["s"] = goal_s  # a shorter drive: a cycle every control step
    (tmp_path / "tmp").mkdir()
    sc = tmp_path / "scenario.json"
    sc.write_text(json.dumps(scenario))
    log, report = tmp_path / "L.mcap", tmp_path / "R.json"
    proc = subprocess.run(
        [sys.executable, "-m", "cli.main", "run", "--scenario", str(sc), "--record", str(log), "--report",
         str(report), "--endpoint", f"tcp/127.0.0.1:{free_port()}",
         "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, cwd=ROOT, timeout=300, env={**os.environ, "TMPDIR": str(tmp_path / "tmp")}, check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert list((tmp_path / "tmp").iterdir()) == []  # the run's temporary folder (the bridge's report) went with it
    _check_recorded(log, report, rate_hz, goal_s, recorded_all_published)


def _check_recorded(log: Path, report: Path, rate_hz: float, goal_s: float, recorded_all_published) -> None:
    r = json.loads(report.read_text())
    services = r["services"]
    rec = services["recorder"]
    assert set(services) == {*STAGES, "recorder"}
    # Each publisher's final count (its last Diagnostics, sent at exit) equals what the recorder has of it,
    # key by key summed per service, with what Zenoh dropped on the way (seq gaps) counted.
    for name in STAGES:
        assert services[name]["final"], name
        assert services[name]["published"] > 0, name
    recorded_all_published(services, STAGES)
    assert rec["final"]
    counts = recorded_counts(read_log(log))
    assert counts.by_key == rec["recorded"] and rec["rejected"] == 0
    # the run id: in the report, the file's metadata and every recorded header
    assert r["run_id"] and run_metadata(log) == {"run_id": r["run_id"], "namespace": "ego"}
    runs = {msgpack.unpackb(m.data)["header"]["run"] for m in read_log(log).messages if m.topic.startswith("fcp/")}
    assert runs == {r["run_id"]}
    frames = counts.by_key[topics.objects("ego")]
    assert frames >= rate_hz * 0.8 * goal_s / 6.0  # the perception rate really was rate_hz
    assert read_log(log).complete
