"""deploy/ for real: the image built, the compose stack run in containers of a real engine.

Marked `containers`: root, docker.io (dockerd), docker-compose and, where the images cannot be
pulled, debootstrap (.ci/run installs what is missing). The test starts dockerd when no engine
answers and stops what it started. deploy/offline-images.sh makes the base and router images where
no registry answers (once a machine: it skips what exists), then compose builds the project image
from this tree and runs it under a project name of the test's own; the router is published on
127.0.0.1:7447 (another free port if 7447 is taken).

The plain stack, under the sim clock paused at 6 s: every service healthy; `fcp status` from the host through the
published port lists the six pipeline services; the optimizer's container killed → its restart policy brings it
back; the `handover` profile's decision-risk takes over and decision is stopped; the clock resumed, the scenario
passes, and the report and the MCAP log are in the fcp-data volume, in which every scene has its one corridor
and path (no cycle lost to the kill or the hand-over), decision-risk's from the pause on. The secure
override with make-certs.sh's certificates: healthy, an operator certificate lists the services,
a client without a certificate or in plain text is refused. `down -v` leaves nothing of either.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import pytest
import zenoh

from common import topics
from common.codec import DecodeError, decode
from common.messages import CorridorMsg, FrenetObstaclesMsg, LocalPathMsg, PartitionMsg, VehicleStateMsg
from common.transport import TransportError, ZenohSettings, list_alive, open_session
from remote.sim_clock import clock_state, wait_paused
from remote.swap import governor_states
from services.recorder.log import read_log

pytestmark = [pytest.mark.containers, pytest.mark.timeout(900)]

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
STAGES = ("perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge")
CONTAINERS = ("perception-proc", "decision", "bounds", "optimizer", "tracker", "vehicle-bridge", "recorder")
HEALTHY_WITHIN = 180.0  # [s] acceptance: every container healthy after `up -d`
RECOVERED_WITHIN = 60.0  # [s] acceptance: a killed optimizer container healthy again
TIME_SCALE = 50.0  # the lockstep at most 50x real time: the drive as fast as the stages answer, the pause still met
PAUSE_AT = 6.0  # [s] of simulated time: the kill and the hand-over, the car nearing the parked cars
RUN_ID = "compose"  # the compose file's default run id (FCP_RUN_ID)
BUILD_ARGS = ("PIP_INDEX_URL", "PIP_EXTRA_INDEX_URL", "PIP_TRUSTED_HOST", "HTTP_PROXY", "HTTPS_PROXY", "NO_PROXY",
              "http_proxy", "https_proxy", "no_proxy")  # passed on to the image build when set
PASS_THROUGH = (*BUILD_ARGS, "DOCKER_HOST")
CONNECT_TIMEOUT = {"connect/timeout_ms": 3000, "connect/exit_on_failure": True}


def until(pred: Callable[[], object], timeout: float, what: str, every: float = 0.25,
          detail: Callable[[], str] = lambda: "") -> object:
    """Poll `pred` until truthy (returned); fail after `timeout` [s] with `detail()` appended."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}\n{detail()}")
        time.sleep(every)


def docker(*args: str, timeout: float = 120.0, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["docker", *args], capture_output=True, check=False, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        pytest.fail(f"docker {' '.join(args)}: exit {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    return proc


def _engine_answers() -> bool:
    try:
        return subprocess.run(["docker", "info"], capture_output=True, check=False, timeout=30).returncode == 0
    except subprocess.TimeoutExpired:
        return False


@pytest.fixture(scope="module")  # the engine this test started stops before the next module
def engine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """A container engine that answers: the running one, else a dockerd started here (and stopped after)."""
    if shutil.which("docker") is None:
        pytest.fail("docker is not installed (apt-get install docker.io; .ci/run installs it)")
    if _engine_answers():
        yield
        return
    if os.geteuid() != 0:
        pytest.skip("no container engine answers and only root can start dockerd")
    dockerd = shutil.which("dockerd", path=f"{os.environ.get('PATH', '')}:/usr/sbin:/sbin")
    if dockerd is None:
        pytest.fail("dockerd is not installed (apt-get install docker.io; .ci/run installs it)")
    log = tmp_path_factory.mktemp("dockerd") / "dockerd.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([dockerd, "--storage-driver=overlay2"], stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    tail = lambda: log.read_text(errors="replace")[-3000:]
    try:
        until(lambda: proc.poll() is not None or _engine_answers(), 60.0, "dockerd to answer", detail=tail)
        assert proc.poll() is None, f"dockerd exited {proc.returncode}:\n{tail()}"
        yield
    finally:
        if proc.poll() is None:
            proc.terminate()  # dockerd stops its containers and the containerd it started
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)


def _build_args() -> list[str]:
    return [a for var in BUILD_ARGS if os.environ.get(var) for a in ("--build-arg", f"{var}={os.environ[var]}")]


@pytest.fixture(scope="module")
def images(engine, deploy) -> None:
    """The base and router images (deploy/offline-images.sh: pulled, made or already there), then the
    project image built by compose from this tree (layers cached by the engine, so a run builds once)."""
    made = subprocess.run(["bash", str(DEPLOY / "offline-images.sh")], capture_output=True, check=False, text=True,
                          timeout=900)
    assert made.returncode == 0, f"offline-images.sh: exit {made.returncode}\n{made.stderr[-3000:]}"
    cmd = [*deploy.compose_cli(), "-f", str(DEPLOY / "docker-compose.yml"), "build", *_build_args()]
    built = subprocess.run(cmd, capture_output=True, check=False, text=True, timeout=900, cwd=DEPLOY,
                           env=_compose_env({}))
    assert built.returncode == 0, f"compose build: exit {built.returncode}\n{(built.stdout + built.stderr)[-3000:]}"


def _compose_env(extra: dict[str, str]) -> dict[str, str]:
    """A clean environment: the compose variables (FCP_*) are the test's, not the caller's shell's."""
    env = {"PATH": os.environ.get("PATH", "/usr/local/bin:/usr/bin:/bin"), "HOME": str(DEPLOY)}
    env |= {k: os.environ[k] for k in PASS_THROUGH if k in os.environ}
    return env | extra


def _router_port() -> int:
    """7447 if the host can publish it, else a free port (a shared CI machine may run another router)."""
    for port in (7447, 0):
        with socket.socket() as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                continue
            return s.getsockname()[1]
    raise RuntimeError("no free port")


@dataclass
class Stack:
    """One compose project of the test: `deploy/docker-compose.yml` (+ overrides) under its own name."""

    cli: list[str]
    files: Sequence[Path]
    env: dict[str, str]
    project: str = field(default_factory=lambda: f"fcpct{uuid.uuid4().hex[:8]}")

    def compose(self, *args: str, timeout: float = 180.0, check: bool = True) -> subprocess.CompletedProcess:
        cmd = [*self.cli, "-p", self.project]
        for f in self.files:
            cmd += ["-f", str(f)]
        proc = subprocess.run([*cmd, *args], capture_output=True, check=False, text=True, timeout=timeout, cwd=DEPLOY,
                              env=self.env)
        if check and proc.returncode != 0:
            pytest.fail(f"compose {' '.join(args)}: exit {proc.returncode}\n{(proc.stdout + proc.stderr)[-3000:]}")
        return proc

    def containers(self) -> dict[str, dict]:
        """compose service name → `docker inspect` of its container (every container of the project)."""
        ids = docker("ps", "-aq", "--filter", f"label=com.docker.compose.project={self.project}").stdout.split()
        if not ids:
            return {}
        info = json.loads(docker("inspect", *ids).stdout)
        return {c["Config"]["Labels"]["com.docker.compose.service"]: c for c in info}

    def health(self) -> dict[str, str]:
        """service → health status ('healthy', 'starting', ...) or the state of a container without a check."""
        out = {}
        for name, c in self.containers().items():
            state = c["State"]
            out[name] = state["Health"]["Status"] if state.get("Health") and state["Running"] else state["Status"]
        return out

    def all_healthy(self, names: Sequence[str] = CONTAINERS) -> bool:
        h = self.health()
        return all(h.get(n) == "healthy" for n in names) and h.get("router") == "running"

    def logs(self, tail: int = 25) -> str:
        return self.compose("logs", "--no-color", f"--tail={tail}", check=False, timeout=60).stdout[-6000:]

    def detail(self) -> str:
        return f"health: {self.health()}\n{self.logs()}"

    def leftovers(self) -> list[str]:
        """Containers, networks and volumes of the project that still exist."""
        label = f"label=com.docker.compose.project={self.project}"
        found = []
        for kind, cmd, fmt in (("container", ("ps", "-a"), "{{.Names}}"), ("network", ("network", "ls"), "{{.Name}}"),
                               ("volume", ("volume", "ls"), "{{.Name}}")):
            found += [f"{kind} {n}" for n in docker(*cmd, "--filter", label, "--format", fmt).stdout.split()]
        return found

    def down(self) -> None:
        self.compose("--profile", "handover", "down", "-v", "--remove-orphans", "--timeout", "10", check=False)


@pytest.fixture
def stack_of(images, deploy, tmp_path) -> Iterator[Callable[..., Stack]]:
    """stack_of(*override_files, **env) → a Stack, torn down (`down -v`) after the test whatever happened."""
    made: list[Stack] = []

    def make(*overrides: Path, **env: str) -> Stack:
        stack = Stack(deploy.compose_cli(), [DEPLOY / "docker-compose.yml", *overrides],
                      _compose_env({"FCP_ROUTER_PORT": str(_router_port()), **env}))
        made.append(stack)
        return stack

    try:
        yield make
    finally:
        for stack in made:
            stack.down()


M = TypeVar("M")


class Traffic:
    """Corridors seen from the host through the published router port (cycle, governor), and the car's newest
    state."""

    def __init__(self, session: zenoh.Session, ns: str = "ego"):
        self.lock = threading.Lock()
        self.corridors: list[tuple[int, str]] = []
        self.state: VehicleStateMsg | None = None
        self._subs = [self._subscribe(session, topics.corridor(ns), CorridorMsg,
                                      lambda m: self.corridors.append((m.header.cycle, m.governor))),
                      self._subscribe(session, topics.vehicle_state(ns), VehicleStateMsg,
                                      lambda m: setattr(self, "state", m))]

    def _subscribe(self, session: zenoh.Session, key: str, model: type[M], keep: Callable[[M], object]
                   ) -> zenoh.Subscriber:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                m = decode(sample.payload.to_bytes(), model)
            except DecodeError:
                return
            with self.lock:
                keep(m)
        return session.declare_subscriber(key, on_sample)

    def where(self) -> str:
        """The car's newest state, as a line."""
        with self.lock:
            st = self.state
        return "no vehicle state yet" if st is None else (
            f"drive t={st.stamp:.1f} s, car at ({st.x:.1f}, {st.y:.1f}) m, {st.speed:.2f} m/s")

    def corridors_of(self, governor: str) -> int:
        with self.lock:
            return sum(1 for _, g in self.corridors if g == governor)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def fcp_status(endpoint: str, *extra: str) -> dict:
    """`fcp status --json --connect ENDPOINT` from the host, as a user runs it."""
    exe = Path(sys.executable).with_name("fcp")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]
    proc = subprocess.run([*cmd, "status", "--json", "--connect", endpoint, "--timeout", "3", *extra],
                          capture_output=True, check=False, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout)["services"]


def copy_out(stack: Stack, service: str, path: str, dest: Path) -> Path:
    """A file of the fcp-data volume, through the container that mounts it (`docker cp` reads volumes)."""
    cid = stack.containers()[service]["Id"]
    docker("cp", f"{cid}:{path}", str(dest))
    return dest


def _in_volume(stack: Stack, path: str) -> bool:
    return stack.compose("exec", "-T", "vehicle-bridge", "test", "-f", path, check=False, timeout=60).returncode == 0


def test_the_stack_in_containers_drives_recovers_a_killed_optimizer_and_hands_over(stack_of, tmp_path):
    """The compose stack under the sim clock, paused at PAUSE_AT s of simulated time: the optimizer's container
    SIGKILLed there, its restart policy brings it back; the governor handed over to the `handover` profile's
    there too; the clock resumed. Every scene has its one corridor and path, and the drive passes."""
    stack = stack_of(FCP_PAUSE_AT=str(PAUSE_AT), FCP_TIME_SCALE=str(TIME_SCALE))
    port = stack.env["FCP_ROUTER_PORT"]
    endpoint = f"tcp/127.0.0.1:{port}"
    t0 = time.monotonic()
    stack.compose("up", "-d")
    until(stack.all_healthy, HEALTHY_WITHIN, "every container healthy", every=0.5, detail=stack.detail)
    print(f"{len(CONTAINERS)} containers healthy and the router up {time.monotonic() - t0:.1f} s after `up -d`")
    assert all(c["RestartCount"] == 0 for c in stack.containers().values()), "a container restarted on its own"

    # From the host, through the published port, as a user checks a deployment.
    alive = fcp_status(endpoint)
    assert set(STAGES) <= set(alive), alive
    # each in its container: an instance id is <hostname>-<pid> (decision's is named), the hostname the container id
    ids = {name.replace("-", "_"): c["Id"][:12] for name, c in stack.containers().items()}
    for name, s in alive.items():
        assert name == "decision" or s["instance"].split("-")[0] == ids[name], (name, s["instance"], ids)

    session = open_session(ZenohSettings(mode="client", connect=(endpoint,), run_id=RUN_ID))
    traffic = Traffic(session)
    try:
        paused = wait_paused(session, "ego", RUN_ID, timeout=120.0)
        assert paused is not None and paused.t == pytest.approx(PAUSE_AT), paused
        # (every frame before the pause has its path: the lockstep pauses between cycles; the MCAP shows it below —
        # at 50x this session may subscribe after the drive has reached the pause, so it need not have seen them)
        # The optimizer's container dies by SIGKILL, as on a crash or the OOM killer. (`docker kill` would be an
        # explicit stop: the engine restarts no container after it, whatever the policy — moby/moby#28396.)
        opt = stack.containers()["optimizer"]
        os.kill(opt["State"]["Pid"], signal.SIGKILL)
        killed = time.monotonic()
        until(lambda: stack.containers()["optimizer"]["RestartCount"] > opt["RestartCount"], 30.0,
              "the restart policy to restart the optimizer", detail=stack.detail)
        until(lambda: stack.health().get("optimizer") == "healthy", RECOVERED_WITHIN,
              "the optimizer container healthy again", every=0.5, detail=stack.detail)
        print(f"optimizer killed at t = {paused.t:.2f} s of the drive ({traffic.where()}): healthy again after "
              f"{time.monotonic() - killed:.1f} s")

        # The governor hand-over of the compose file's `handover` profile, the clock still paused.
        stack.compose("--profile", "handover", "up", "-d", "decision-risk")

        def roles() -> dict[str, str]:
            return {g["instance"]: g["role"] for g in governor_states(session, "ego", run_id=RUN_ID)[0]}

        until(lambda: roles() == {"decision-main": "standby", "decision-risk": "active"}, 120.0,
              "decision-risk governing, decision-main standing by", detail=stack.detail)
        stack.compose("stop", "decision")
        stopped = stack.containers()["decision"]["State"]
        assert stopped["Status"] == "exited" and stopped["ExitCode"] == 0, stopped
        clock_state(session, "ego", RUN_ID, resume="")
        until(lambda: traffic.corridors_of("decision-risk") > 30, 120.0, "30 corridors of decision-risk",
              detail=stack.detail)
        assert stack.containers()["decision"]["State"]["Status"] == "exited"  # stopped stays stopped
    finally:
        traffic.close()
        session.close()

    # The scenario's report and the MCAP log, in the fcp-data volume.
    until(lambda: _in_volume(stack, "/data/report.json"), 300.0, "the report in the fcp-data volume", every=1.0,
          detail=stack.detail)
    report = json.loads(copy_out(stack, "vehicle-bridge", "/data/report.json", tmp_path / "report.json").read_text())
    verdict = {k: report[k] for k in ("passed", "reached_goal", "completion_time", "collision", "first_collision",
                                      "left_road", "error", "clock")}
    assert report["passed"] and report["reached_goal"] and not report["collision"], (verdict, stack.logs(60))
    assert report["clock"] == "sim" and report["error"] is None, verdict
    print(f"the drive: completion {report['completion_time']:.2f} s, min obstacle distance "
          f"{report['metrics']['min_obstacle_distance']:.3f} m")
    stack.compose("stop", "recorder")  # closes the MCAP file (summary and index written)
    log = read_log(copy_out(stack, "recorder", "/data/run.mcap", tmp_path / "run.mcap"))
    check_no_cycle_lost(log, switch=paused.frame)

    stack.down()
    assert stack.leftovers() == [], stack.leftovers()
    print(f"the plain stack: {time.monotonic() - t0:.1f} s from `up -d` to nothing left")


def check_no_cycle_lost(log, switch: int) -> None:
    """Every scene the Data Processor made has exactly one corridor, built from a partition of the governor it
    names, and a local path: a lockstep drive waits for each (a step lost on the way is sent again), the kill and
    the hand-over were made with the clock paused. The governors change once, at cycle `switch`, from
    decision-main to decision-risk."""
    ns = "ego"
    scenes = sorted({m.header.cycle for _, m in log.decoded(topics.frenet_obstacles(ns), FrenetObstaclesMsg)})
    corridors: dict[int, set[tuple[str, int, int | None]]] = defaultdict(set)  # a step sent again: the same twice
    for _, m in log.decoded(topics.corridor(ns), CorridorMsg):
        corridors[m.header.cycle].add((m.governor, m.epoch, m.partition_cycle))
    partitions: dict[int, set[tuple[str, int]]] = defaultdict(set)
    for _, m in log.decoded(topics.partition(ns), PartitionMsg):
        partitions[m.header.cycle].add((m.governor, m.epoch))
    paths = {m.header.cycle for _, m in log.decoded(topics.local_path(ns), LocalPathMsg)}
    assert scenes == list(range(len(scenes))) and len(scenes) > 200, f"{len(scenes)} scenes recorded"
    assert [c for c in scenes if c not in corridors] == [] and [c for c in scenes if c not in paths] == []
    for c in scenes:
        assert len(corridors[c]) == 1, f"cycle {c}: corridors {corridors[c]}"
        [(governor, epoch, held)] = corridors[c]
        assert held is None and (governor, epoch) in partitions[c], f"cycle {c}: {governor} {epoch} {held}"
        assert governor == ("decision-main" if c < switch else "decision-risk"), (c, governor)
    print(f"{len(scenes)} scenes, each with one corridor and a path; decision-risk from cycle {switch}")


def test_the_secure_stack_is_healthy_and_refuses_a_client_without_certificate(stack_of, deploy, tmp_path):
    certs = deploy.make_certs(tmp_path / "certs")
    # The containers run as uid 1000 and the keys are private to their owner (make-certs.sh, README).
    for p in [certs, *certs.rglob("*")]:
        os.chown(p, 1000, 1000)
    stack = stack_of(DEPLOY / "docker-compose.secure.yml", FCP_CERTS=str(certs))
    port = stack.env["FCP_ROUTER_PORT"]
    t0 = time.monotonic()
    stack.compose("up", "-d")
    until(stack.all_healthy, HEALTHY_WITHIN, "every container of the secure stack healthy", every=0.5,
          detail=stack.detail)
    print(f"secure stack healthy {time.monotonic() - t0:.1f} s after `up -d`")

    def client(name: str) -> ZenohSettings:
        out = tmp_path / f"{name}.json"
        deploy.profile("client-secure", out, certs=certs / "operator", connect=[f"tls/127.0.0.1:{port}"],
                       extra=CONNECT_TIMEOUT)
        return ZenohSettings(config_file=out)

    # The operator's certificate: the host joins over mutual TLS and sees the pipeline.
    session = open_session(client("operator"))
    try:
        alive = until(lambda: {a.service for a in list_alive(session, "ego", timeout=3.0)} >= set(STAGES), 30.0,
                      "the six stages alive over TLS")
        assert alive
    finally:
        session.close()

    # No client certificate: the router demands one.
    no_cert = client("no-cert").config_file
    cfg = zenoh.Config.from_file(str(no_cert))
    for key in ("connect_certificate", "connect_private_key"):
        cfg.insert_json5(f"transport/link/tls/{key}", "null")
    cfg.insert_json5("transport/link/tls/enable_mtls", "false")
    no_cert.write_text(str(cfg))
    with pytest.raises(TransportError, match="cannot open zenoh session"):
        open_session(ZenohSettings(config_file=no_cert)).close()
    # Plain text on the TLS port: no session either.
    plain = deploy.profile("client", tmp_path / "plain.json", connect=[f"tcp/127.0.0.1:{port}"], extra=CONNECT_TIMEOUT)
    with pytest.raises(TransportError, match="cannot open zenoh session"):
        open_session(ZenohSettings(config_file=plain)).close()

    stack.down()
    assert stack.leftovers() == [], stack.leftovers()
