"""`fcp status` over real Zenoh: every instance of a service, and with --run-id that run's only."""

import json
import subprocess
import sys
from pathlib import Path

from common.transport import ServiceRuntime, list_alive

ROOT = Path(__file__).parents[2]


def _status(settings, *extra: str) -> dict:
    out = subprocess.run([sys.executable, "-m", "cli.main", "status", "--json", "--timeout", "3", "--connect",
                          settings.connect[0], "--namespace", settings.namespace, *extra],
                         capture_output=True, text=True, cwd=ROOT, timeout=120, check=True).stdout
    return json.loads(out)


def test_status_lists_every_instance_and_with_a_run_id_that_runs_only(zenoh_settings, wait_for):
    ours = zenoh_settings.model_copy(update={"run_id": "ours"})
    theirs = zenoh_settings.model_copy(update={"run_id": "theirs"})
    with ServiceRuntime("decision", ours, instance="a") as a, ServiceRuntime("decision", ours, instance="b") as b, \
            ServiceRuntime("decision", theirs, instance="c") as c:
        for rt in (a, b, c):
            rt.start()
        wait_for(lambda: len(list_alive(a.session, zenoh_settings.namespace)) == 3, timeout=30.0,
                 what="three liveliness tokens")
        every = _status(zenoh_settings)
        assert sorted((i["instance"], i["run_id"]) for i in every["instances"]) == [
            ("a", "ours"), ("b", "ours"), ("c", "theirs")]
        assert every["services"]["decision"]["instance"] == "a"  # by name: the first instance
        mine = _status(zenoh_settings, "--run-id", "ours")
        assert sorted(i["instance"] for i in mine["instances"]) == ["a", "b"]
        assert all(i["pid"] is not None for i in mine["instances"])
