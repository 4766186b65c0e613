"""The secure profile (deploy/zenoh/*-secure.json5, deploy/make-certs.sh) against real Zenoh sessions.

A router with mutual TLS and the access-control list runs on loopback; clients join with the
certificates make-certs.sh wrote. Without a valid certificate, or in plain text, no session opens;
an authenticated identity the ACL does not allow cannot put a command that reaches the bridge;
the whole pipeline runs under the ACL.
"""

from __future__ import annotations

import socket
import subprocess
import threading
import time
import uuid
from pathlib import Path

import pytest
import zenoh

from common import topics
from common.codec import decode, encode
from common.messages import CommandMsg, Header, LocalPathMsg, ReferencePathMsg
from common.transport import TransportError, ZenohSettings, list_alive, open_router, open_session, query_status

pytestmark = pytest.mark.security

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "paper_comparative.json"
CONNECT_TIMEOUT = {"connect/timeout_ms": 3000, "connect/exit_on_failure": True}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def secure_router(deploy, certs, tmp_path):
    """`tls/127.0.0.1:<port>` of a router-mode session with the secure router profile."""
    endpoint = f"tls/127.0.0.1:{_port()}"
    cfg = deploy.profile("router-secure", tmp_path / "router.json", certs=certs / "router", listen=[endpoint])
    router = open_router([endpoint], cfg)
    try:
        yield endpoint
    finally:
        router.close()


def _client(deploy, folder: Path, endpoint: str, namespace: str = "ego", ca: Path | None = None) -> ZenohSettings:
    """Client settings: the secure client profile with the certificate folder `folder`
    (`ca`: trust this CA file instead of the folder's ca.pem)."""
    extra = {**CONNECT_TIMEOUT, **({"transport/link/tls/root_ca_certificate": str(ca)} if ca else {})}
    out = folder.parent / "profiles"
    out.mkdir(exist_ok=True)
    cfg = deploy.profile("client-secure", out / f"{folder.name}-{uuid.uuid4().hex[:6]}.json", certs=folder,
                         connect=[endpoint], extra=extra)
    return ZenohSettings(config_file=cfg, namespace=namespace)


def _rogue_identity(folder: Path, cn: str, ca: Path | None) -> Path:
    """A certificate for `cn`, signed by `ca` (a folder with ca.pem/ca.key) or self-signed."""
    folder.mkdir(parents=True)
    key, cert = folder / "key.pem", folder / "cert.pem"
    run = lambda *a: subprocess.run(a, check=True, capture_output=True, timeout=30)
    run("openssl", "genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(key))
    ext = folder / "ext"
    ext.write_text(f"basicConstraints=CA:FALSE\nextendedKeyUsage=clientAuth\nsubjectAltName=DNS:{cn}\n")
    if ca is None:
        run("openssl", "req", "-x509", "-new", "-key", str(key), "-subj", f"/CN={cn}", "-days", "2",
            "-addext", f"subjectAltName=DNS:{cn}", "-out", str(cert))
    else:
        csr = folder / "csr"
        run("openssl", "req", "-new", "-key", str(key), "-subj", f"/CN={cn}", "-out", str(csr))
        run("openssl", "x509", "-req", "-in", str(csr), "-CA", str(ca / "ca.pem"), "-CAkey", str(ca / "ca.key"),
            "-CAcreateserial", "-CAserial", str(folder / "srl"), "-days", "2", "-extfile", str(ext),
            "-out", str(cert))
        (folder / "ca.pem").write_bytes((ca / "ca.pem").read_bytes())
    return folder


def _refused(settings: ZenohSettings) -> str:
    try:
        session = open_session(settings)
    except TransportError as err:
        return str(err)
    session.close()
    pytest.fail(f"a session opened with {settings.config_file}")


def test_a_client_with_the_ca_certificate_opens_a_session(deploy, certs, secure_router):
    session = open_session(_client(deploy, certs / "operator", secure_router))
    session.close()


def test_a_client_without_a_valid_certificate_cannot_connect(deploy, certs, tmp_path, secure_router):
    # no client certificate at all: the router demands one (mTLS)
    no_cert = deploy.profile("client-secure", tmp_path / "nocert.json", certs=certs / "operator",
                             connect=[secure_router], extra=CONNECT_TIMEOUT)
    cfg = zenoh.Config.from_file(str(no_cert))
    for key in ("connect_certificate", "connect_private_key"):
        cfg.insert_json5(f"transport/link/tls/{key}", "null")
    cfg.insert_json5("transport/link/tls/enable_mtls", "false")
    no_cert.write_text(str(cfg))
    assert "cannot open zenoh session" in _refused(ZenohSettings(config_file=no_cert))
    # a self-signed certificate that claims a trusted name
    _refused(_client(deploy, _rogue_identity(tmp_path / "self-signed", "tracker", None), secure_router,
                     ca=certs / "ca.pem"))
    # a certificate from another CA, for a name the ACL trusts
    other = deploy.make_certs(tmp_path / "other-ca")
    _refused(_client(deploy, other / "tracker", secure_router, ca=certs / "ca.pem"))


def test_plain_text_connections_are_refused(deploy, tmp_path, secure_router):
    port = secure_router.rsplit(":", 1)[1]
    # a Zenoh client speaking plain TCP to the TLS port
    plain = deploy.profile("client", tmp_path / "plain.json", connect=[f"tcp/127.0.0.1:{port}"], extra=CONNECT_TIMEOUT)
    assert "cannot open zenoh session" in _refused(ZenohSettings(config_file=plain))
    # and at the socket level: plain bytes get no Zenoh answer, the router drops the connection
    with socket.create_connection(("127.0.0.1", int(port)), timeout=5) as s:
        s.sendall(b"\x00" * 64)
        s.settimeout(5)
        try:
            data = s.recv(1024)
        except ConnectionResetError:
            data = b""
        # the TLS layer answers with an alert record (0x15) or just closes; never a Zenoh frame
        assert data == b"" or data[0] == 0x15, data[:16]
    # the router's secure profile has no plain-text listener to fall back on
    listeners = zenoh.Config.from_file(str(deploy.profiles / "router-secure.json5")).get_json("listen/endpoints")
    assert "tcp/" not in listeners and "tls/" in listeners


class _Commands:
    """Every Command seen on the key, by its `reason` (who sent it)."""

    def __init__(self):
        self.by_sender: dict[str, int] = {}
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes(), CommandMsg)
        with self.lock:
            self.by_sender[msg.reason] = self.by_sender.get(msg.reason, 0) + 1

    def count(self, sender: str) -> int:
        with self.lock:
            return self.by_sender.get(sender, 0)


def _command(sender: str) -> bytes:
    return encode(CommandMsg(header=Header(stamp_ns=time.time_ns(), seq=0, source=sender, cycle=0), speed=0.0,
                             accel=0.0, steer=0.0, stop=True, reason=sender, path_cycle=None))


def test_an_identity_the_acl_does_not_allow_cannot_command_the_bridge(deploy, certs, tmp_path, secure_router,
                                                                      services, wait_for):
    ns = f"t{uuid.uuid4().hex[:8]}"
    bridge_cfg = _client(deploy, certs / "vehicle_bridge", secure_router, ns).config_file
    bridge = services.service("vehicle_bridge", "--zenoh-config", str(bridge_cfg), "--namespace", ns,
                              "--instance", "b1", "--scenario", str(SCENARIO), "--start-timeout", "600")
    intruder = _rogue_identity(tmp_path / "intruder", "intruder", certs)  # signed by our CA, unknown to the ACL
    folders = {who: certs / who for who in ("operator", "recorder", "tracker", "optimizer")} | {"intruder": intruder}
    sessions = {who: open_session(_client(deploy, folder, secure_router, ns)) for who, folder in folders.items()}
    try:
        seen = _Commands()
        sub = sessions["recorder"].declare_subscriber(topics.command(ns), seen)
        wait_for(lambda: any(a.service == "vehicle_bridge" for a in list_alive(sessions["operator"], ns, 0.5))
                 or bridge.poll() is not None, timeout=60.0, what="the bridge's liveliness token")
        assert bridge.poll() is None, services.logs()
        rounds = 20
        for _ in range(rounds):
            for who in ("optimizer", "intruder", "tracker"):
                sessions[who].put(topics.command(ns), _command(who))
            time.sleep(0.02)

        def bridge_status():
            found = query_status(sessions["operator"], ns, "vehicle_bridge", timeout=2.0)
            return found[0] if found else None

        # every allowed command came through the router (to the recorder identity and to the bridge) …
        wait_for(lambda: seen.count("tracker") == rounds, timeout=10.0, what="the tracker's commands")
        key = topics.command(ns)
        wait_for(lambda: (d := bridge_status()) is not None and d.received + d.dropped_by_key.get(key, 0) >= rounds,
                 timeout=10.0, what="the bridge counting the tracker's commands")
        d = bridge_status()
        # … and nothing the ACL denies, though it was sent interleaved with the allowed ones
        assert seen.count("optimizer") == 0 and seen.count("intruder") == 0, seen.by_sender
        assert d.received + d.dropped_by_key.get(key, 0) == rounds, d
        assert d.rejected == 0
        # the denied identities were authenticated: their sessions stand, connected to the router
        assert all(list(sessions[who].info.routers_zid()) for who in ("optimizer", "intruder"))
        sub.undeclare()

        # the route: the bridge's answer arrives, a forged one from another identity does not
        def forge(query: zenoh.Query) -> None:
            query.reply(topics.reference(ns), b"forged route")
            query.drop()

        def pong(query: zenoh.Query) -> None:
            query.reply(ping_key, b"pong")
            query.drop()

        def answers(key: str) -> list[bytes]:
            return [r.ok.payload.to_bytes() for r in sessions["operator"].get(
                key, timeout=2.0, consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None]

        ping_key = topics.admin(ns, "forger", "ping")
        fake = sessions["optimizer"].declare_queryable(topics.reference(ns), forge)
        ping = sessions["optimizer"].declare_queryable(ping_key, pong)  # the router takes declarations in order:
        wait_for(lambda: answers(ping_key), timeout=10.0, what="the forger's queryables")  # both are known now
        route = answers(topics.reference(ns))
        fake.undeclare()
        ping.undeclare()
        assert route and b"forged route" not in route
        assert all(decode(a, ReferencePathMsg).header.source == "vehicle_bridge" for a in route)
    finally:
        for s in sessions.values():
            s.close()


def test_the_pipeline_runs_under_the_access_control_list(deploy, certs, secure_router, services, wait_for):
    """Every stage with its own identity: paths reach the tracker, commands reach the bridge."""
    ns = f"t{uuid.uuid4().hex[:8]}"
    for name in ("perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge"):
        cfg = _client(deploy, certs / name, secure_router, ns).config_file
        extra = ["--scenario", str(SCENARIO), "--time-scale", "2"] if name == "vehicle_bridge" else []
        services.service(name, "--zenoh-config", str(cfg), "--namespace", ns, *extra)
    paths: list[int] = []
    with open_session(_client(deploy, certs / "recorder", secure_router, ns)) as session:
        session.declare_subscriber(topics.local_path(ns),
                                   lambda s: paths.append(decode(s.payload.to_bytes(), LocalPathMsg).header.cycle))

        def bridge_running():
            assert all(p.poll() is None for p in services.procs.values()), services.logs()
            found = query_status(session, ns, "vehicle_bridge", timeout=1.0)
            return found and found[0].state == "running" and found[0].received > 50 and len(paths) >= 10

        wait_for(bridge_running, timeout=120.0, what="the pipeline driving the car under the ACL")
        status = {d.service: d for d in query_status(session, ns, timeout=2.0)}
    assert set(status) == {"perception_proc", "decision", "bounds", "optimizer", "tracker", "vehicle_bridge"}
    assert all(d.rejected == 0 for d in status.values())
    assert all(d.published > 0 for d in status.values()), {n: d.published for n, d in status.items()}
