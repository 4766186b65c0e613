"""deploy/: the compose files validate with docker-compose and describe the topology we test.

No container engine runs here; `docker compose config` / `docker-compose config` validate and
normalise the files without one (.ci/run installs Debian's docker-compose when neither exists).
The normalised output is then checked against what the multi-host and security tests exercise.
"""

from __future__ import annotations

import importlib
import json
import re
import subprocess
import sys
import tomllib
import uuid
from pathlib import Path

import pytest
import yaml
import zenoh

from common import topics
from common.transport import ServiceRuntime

pytestmark = pytest.mark.multihost

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
COMPOSE = DEPLOY / "docker-compose.yml"
SECURE = DEPLOY / "docker-compose.secure.yml"
STAGES = ("perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge")
FCP_SERVICES = (*STAGES, "recorder")


def compose_config(cli: list[str], *files: Path, profiles: tuple[str, ...] = ()) -> dict:
    cmd = list(cli)
    for f in files:
        cmd += ["-f", str(f)]
    for p in profiles:
        cmd += ["--profile", p]
    proc = subprocess.run([*cmd, "config"], capture_output=True, text=True, timeout=60, cwd=DEPLOY,
                          env={"PATH": "/usr/local/bin:/usr/bin:/bin", "HOME": str(DEPLOY)}, check=False)
    assert proc.returncode == 0, proc.stderr
    return yaml.safe_load(proc.stdout)


def mounts(service: dict) -> dict[str, str]:
    """container path → host path (bind) or volume name, for either CLI's output format."""
    out = {}
    for v in service.get("volumes", []):
        if isinstance(v, str):
            source, target = v.split(":")[:2]
        else:
            source, target = v["source"], v["target"]
        out[target] = source
    return out


def service_name(command: list[str]) -> str:
    """The fcp service a container runs: `fcp service NAME ...` or `python -m services.NAME ...`."""
    if command[:2] == ["fcp", "service"]:
        return command[2]
    assert command[:2] == ["python", "-m"] and command[2].startswith("services."), command
    return command[2].removeprefix("services.")


@pytest.fixture(scope="module")
def plain(deploy) -> dict:
    return compose_config(deploy.compose_cli(), COMPOSE, profiles=("handover",))


@pytest.fixture(scope="module")
def secure(deploy) -> dict:
    return compose_config(deploy.compose_cli(), COMPOSE, SECURE, profiles=("handover",))


def test_compose_files_validate_with_the_compose_cli(deploy):
    for files in ((COMPOSE,), (COMPOSE, SECURE)):
        cmd = deploy.compose_cli()
        for f in files:
            cmd += ["-f", str(f)]
        proc = subprocess.run([*cmd, "config", "-q"], capture_output=True, text=True, timeout=60, cwd=DEPLOY, check=False)
        assert proc.returncode == 0, f"{' '.join(cmd)} config: {proc.stderr}"


def test_the_router_is_the_zenoh_image_with_the_mounted_router_profile(plain):
    router = plain["services"]["router"]
    image, _, tag = router["image"].partition(":")
    assert image == "eclipse/zenoh" and re.fullmatch(r"\d+\.\d+\.\d+", tag), router["image"]
    assert router["command"][:2] == ["-c", "/zenoh/router.json5"]
    assert Path(mounts(router)["/zenoh/router.json5"]) == DEPLOY / "zenoh" / "router.json5"
    ports = [str(p if isinstance(p, str) else f"{p['published']}:{p['target']}") for p in router["ports"]]
    assert any(p.endswith("7447:7447") for p in ports), ports
    cfg = zenoh.Config.from_file(str(DEPLOY / "zenoh" / "router.json5"))
    assert json.loads(cfg.get_json("mode")) == "router"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/[::]:7447"]


def test_one_client_container_per_service_with_healthcheck_and_restart(plain):
    services = plain["services"]
    by_service: dict[str, list[str]] = {}
    for cname, svc in services.items():
        if cname == "router":
            continue
        name = service_name(svc["command"])
        by_service.setdefault(name, []).append(cname)
        assert svc["image"] == "fcp:0.1.0" and svc["build"]["dockerfile"] == "deploy/Dockerfile", cname
        assert Path(svc["build"]["context"]) == ROOT, cname
        assert "router" in svc["depends_on"], cname
        # client mode, through the mounted client profile, to the router by its service name
        cmd = svc["command"]
        assert cmd[cmd.index("--zenoh-config") + 1] == "/zenoh/client.json5", cname
        assert Path(mounts(svc)["/zenoh/client.json5"]) == DEPLOY / "zenoh" / "client.json5", cname
        assert "--listen" not in cmd and "--mode" not in cmd, cname
        # healthy = its liveliness token is up (fcp status --service NAME exits 1 otherwise)
        test = svc["healthcheck"]["test"]
        assert test[0] == "CMD" and test[1:5] == ["fcp", "status", "--service", name], cname
        assert test[test.index("--zenoh-config") + 1] == "/zenoh/client.json5", cname
    assert set(by_service) == set(FCP_SERVICES), by_service
    assert sorted(by_service["decision"]) == ["decision", "decision-risk"]
    assert all(len(v) == 1 for k, v in by_service.items() if k != "decision"), by_service
    assert all(services[c]["restart"] == "unless-stopped" for cs in by_service.values() for c in cs)
    client = zenoh.Config.from_file(str(DEPLOY / "zenoh" / "client.json5"))
    assert json.loads(client.get_json("mode")) == "client"
    assert json.loads(client.get_json("connect/endpoints")) == ["tcp/router:7447"]
    assert not json.loads(client.get_json("scouting/multicast/enabled"))


def test_every_container_command_is_accepted_by_its_service(plain, capsys):
    """Every flag a container passes exists in that service's parser (`--help` text)."""
    from cli.commands.run import SERVICES

    for cname, svc in plain["services"].items():
        if cname == "router":
            continue
        cmd = svc["command"]
        name = service_name(cmd)
        if cmd[0] == "fcp":
            assert name in SERVICES, f"{cname}: `fcp service {name}` is not a known service"
        module = importlib.import_module(f"services.{name}.node")
        with pytest.raises(SystemExit) as done:
            module.main(["--help"])
        assert done.value.code == 0
        helptext = capsys.readouterr().out
        for flag in (a for a in cmd if a.startswith("--")):
            assert re.search(rf"(^|\s){re.escape(flag)}\b", helptext), f"{cname}: {flag} not a flag of {name}"


def test_recorder_and_bridge_write_to_the_data_volume(plain):
    services = plain["services"]
    assert "fcp-data" in plain["volumes"]
    rec = services["recorder"]
    assert mounts(rec)["/data"] == "fcp-data"
    assert any(a.startswith("/data/") and a.endswith(".mcap") for a in rec["command"]), rec["command"]
    bridge = services["vehicle-bridge"]
    assert mounts(bridge)["/data"] == "fcp-data"
    assert bridge["command"][bridge["command"].index("--report") + 1].startswith("/data/")


def test_the_governor_handover_container_is_a_second_decision_instance(plain):
    main, risk = plain["services"]["decision"], plain["services"]["decision-risk"]
    assert risk["profiles"] == ["handover"] and "profiles" not in main  # plain `up` starts only the main one
    inst = lambda svc: svc["command"][svc["command"].index("--instance") + 1]
    assert inst(main) != inst(risk)
    assert risk["command"][risk["command"].index("--policy") + 1] == "risk"


def test_the_secure_override_swaps_profiles_and_mounts_each_identity(secure):
    services = secure["services"]
    router = mounts(services["router"])
    assert Path(router["/zenoh/router.json5"]) == DEPLOY / "zenoh" / "router-secure.json5"
    assert Path(router["/certs/self"]) == DEPLOY / "certs" / "router"
    for cname, svc in services.items():
        if cname == "router":
            continue
        m = mounts(svc)
        assert Path(m["/zenoh/client.json5"]) == DEPLOY / "zenoh" / "client-secure.json5", cname
        assert Path(m["/certs/self"]) == DEPLOY / "certs" / service_name(svc["command"]), cname
    client = zenoh.Config.from_file(str(DEPLOY / "zenoh" / "client-secure.json5"))
    assert json.loads(client.get_json("connect/endpoints")) == ["tls/router:7447"]
    tls = json.loads(client.get_json("transport/link/tls"))
    assert tls["enable_mtls"] and all(tls[k].startswith("/certs/self/") for k in
                                      ("root_ca_certificate", "connect_certificate", "connect_private_key"))


def _acl_writers(message: str = "put") -> dict[str, set[str]]:
    """Key expression → the certificate CNs the secure router lets send `message` on it (ingress)."""
    acl = json.loads(zenoh.Config.from_file(str(DEPLOY / "zenoh" / "router-secure.json5")).get_json("access_control"))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: set(s["cert_common_names"]) for s in acl["subjects"]}
    writers: dict[str, set[str]] = {}
    for policy in acl["policies"]:
        for rid in policy["rules"]:
            r = rules[rid]
            if r["permission"] == "allow" and message in r["messages"] and "ingress" in r.get("flows", ["ingress"]):
                for key in r["key_exprs"]:
                    for sid in policy["subjects"]:
                        writers.setdefault(key, set()).update(subjects[sid])
    return writers


@pytest.mark.security
def test_the_acl_gives_each_channel_its_one_writer():
    writers = _acl_writers()
    assert writers.pop("fcp/*/control/command") == {"tracker"}
    assert writers.pop("fcp/*/vehicle/state") == {"vehicle_bridge"}
    assert writers.pop("fcp/*/perception/objects") == {"vehicle_bridge"}
    assert writers.pop("fcp/*/route/reference") == {"vehicle_bridge"}
    assert writers.pop("fcp/*/frenet/obstacles") == {"perception_proc"}
    assert writers.pop("fcp/*/decision/partition") == {"decision"}
    assert writers.pop("fcp/*/corridor") == {"bounds"}
    assert writers.pop("fcp/*/path/local") == {"optimizer"}
    assert set(writers) == {"fcp/*/diag/**"}  # diagnostics and admin events: every identity
    # the keys are the ones the services use
    for ch in topics.Channel:
        assert f"fcp/*/{ch.value}" in _acl_writers(), ch
    # answers: admin queries from every identity, the route only from the bridge, the newest corridor (a
    # joining governor's query) only from bounds
    repliers = _acl_writers("reply")
    assert repliers.pop("fcp/*/route/reference") == {"vehicle_bridge"}
    assert repliers.pop("fcp/*/corridor") == {"bounds"}
    assert set(repliers) == {"fcp/*/admin/**"}


def test_image_is_pinned_and_runs_as_a_non_root_user(plain):
    text = (DEPLOY / "Dockerfile").read_text()
    # the base is a build argument whose default is a pinned image, the same default the compose file passes
    assert re.search(r"^FROM\s+\$\{BASE_IMAGE\}\s*$", text, re.MULTILINE), "FROM is not ${BASE_IMAGE}"
    base = re.search(r"^ARG BASE_IMAGE=(\S+)", text, re.MULTILINE).group(1)
    assert re.fullmatch(r"python:\d+\.\d+\.\d+-slim-\w+", base), base
    assert all(svc["build"]["args"]["BASE_IMAGE"] == base
               for svc in plain["services"].values() if "build" in svc)
    # every package pyproject installs is copied into the image (runtime/ and tools/ once were not)
    copied = set(re.findall(r"^COPY\s+(\w+)\s+\1\s*$", text, re.MULTILINE))
    includes = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    assert {pattern.rstrip("*") for pattern in includes} <= copied, copied
    users = re.findall(r"^USER\s+(\S+)", text, re.MULTILINE)
    assert users and users[-1] not in ("root", "0"), users
    assert "-r deploy/requirements.lock" in text
    lock = {}
    for line in (DEPLOY / "requirements.lock").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, version = line.partition("==")
            assert re.fullmatch(r"[\w.]+", version), line
            lock[re.sub(r"[-_.]+", "-", name).lower()] = version
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    for dep in project["dependencies"]:
        name = re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9_.\-]+", dep).group(0)).lower()
        assert name in lock, f"{name} (pyproject) is not pinned in deploy/requirements.lock"


def test_no_private_key_is_committed_and_generated_certs_are_ignored(certs):
    tracked = subprocess.run(["git", "ls-files", "deploy"], capture_output=True, text=True, cwd=ROOT, check=False).stdout.split()
    for path in tracked:
        assert "PRIVATE KEY" not in (ROOT / path).read_text(errors="replace"), path
    probe = DEPLOY / "certs" / "tracker" / "key.pem"
    ignored = subprocess.run(["git", "check-ignore", "-q", str(probe)], cwd=ROOT, check=False)
    assert ignored.returncode == 0, "deploy/certs/ is not git-ignored"
    # what make-certs.sh wrote: keys private to the user, every identity of the ACL, chained to the CA
    for name in ("router", *FCP_SERVICES, "operator"):
        assert (certs / name / "key.pem").stat().st_mode & 0o077 == 0, name
        verify = subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.pem"), str(certs / name / "cert.pem")],
                                capture_output=True, text=True, check=False)
        assert verify.returncode == 0, verify.stdout + verify.stderr
    subject = subprocess.run(["openssl", "x509", "-in", str(certs / "tracker" / "cert.pem"), "-noout", "-subject"],
                             capture_output=True, text=True, check=False).stdout
    assert "CN = tracker" in subject or "CN=tracker" in subject


def test_status_service_filter_is_the_healthcheck(zenoh_endpoint, wait_for):
    """`fcp status --service NAME` exits 0 while NAME holds a liveliness token, 1 otherwise."""
    from common.transport import ZenohSettings

    ns = f"t{uuid.uuid4().hex[:8]}"
    settings = ZenohSettings(mode="client", connect=(zenoh_endpoint,), namespace=ns)

    def status(name: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "cli.main", "status", "--service", name, "--json",
                               "--connect", zenoh_endpoint, "--namespace", ns, "--timeout", "2"],
                              capture_output=True, text=True, cwd=ROOT, timeout=60, check=False)

    with ServiceRuntime("tracker", settings, instance="t1") as rt:
        rt.start()
        up = status("tracker")
        assert up.returncode == 0, up.stdout + up.stderr
        assert set(json.loads(up.stdout)["services"]) == {"tracker"}
        down = status("bounds")
        assert down.returncode == 1 and json.loads(down.stdout) == {"services": {}, "instances": []}


def test_every_service_container_shares_one_run_id(plain):
    """One run for the whole deployment (issue 14): the services reject messages of another run."""
    runs = set()
    for cname, svc in plain["services"].items():
        if cname == "router":
            continue
        env = svc.get("environment") or {}
        env = dict(e.split("=", 1) for e in env) if isinstance(env, list) else env
        runs.add(env.get("FCP_RUN_ID"))
    assert len(runs) == 1 and None not in runs and "" not in runs, runs
