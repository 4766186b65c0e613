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


def test_status_shows_each_governors_policy_role_and_epoch(zenoh_settings, wait_for):
    """A real governor: `fcp status` shows the policy it decides with, before and after `fcp swap`."""
    sys.path.insert(0, str(ROOT / "tests" / "services"))
    from node_helpers import Harness, Node

    ours = zenoh_settings.model_copy(update={"run_id": "ours"})
    h = Harness(ours)
    gov = Node("decision", ours, "--run-id", "ours", "--instance", "dg-1", "--policy", "hysteresis")
    try:
        h.start(gov, wait_for=wait_for)
        wait_for(lambda: _status(zenoh_settings, "--run-id", "ours")["services"]["decision"].get("role") == "active",
                 timeout=30.0, what="the governor active")
        [shown] = _status(zenoh_settings, "--run-id", "ours")["instances"]
        assert (shown["instance"], shown["policy"], shown["role"], shown["epoch"]) == ("dg-1", "hysteresis", "active", 1)
        subprocess.run([sys.executable, "-m", "cli.main", "swap", "decision", "risk", "--connect", ours.connect[0],
                        "--namespace", ours.namespace, "--run-id", "ours"], cwd=ROOT, timeout=120, check=True,
                       capture_output=True)
        assert _status(zenoh_settings, "--run-id", "ours")["services"]["decision"]["policy"] == "risk"
        text = subprocess.run([sys.executable, "-m", "cli.main", "status", "--connect", ours.connect[0],
                               "--namespace", ours.namespace], capture_output=True, text=True, cwd=ROOT, timeout=120,
                              check=True).stdout
        assert "dg-1" in text and "active, policy risk, epoch 1" in text
    finally:
        gov.stop()
        h.close()
