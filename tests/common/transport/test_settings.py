"""Zenoh settings from the shared flags, a config file and the environment; sessions that cannot open."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from pydantic import ValidationError

from common.transport import (
    DEFAULT_ENDPOINT,
    TX_QUEUE_DATA,
    TransportError,
    ZenohSettings,
    add_zenoh_args,
    open_session,
)


def _parse(argv: list[str]) -> ZenohSettings:
    return ZenohSettings.from_args(add_zenoh_args(argparse.ArgumentParser()).parse_args(argv))


def _cfg(settings: ZenohSettings, key: str):
    return json.loads(settings.zenoh_config().get_json(key))


def test_default_settings_are_a_loopback_client_without_multicast():
    s = _parse([])
    assert s == ZenohSettings()
    assert _cfg(s, "mode") == "client"
    assert _cfg(s, "connect/endpoints") == [DEFAULT_ENDPOINT] == ["tcp/127.0.0.1:7447"]
    assert _cfg(s, "scouting/multicast/enabled") is False
    assert s.namespace == "ego"
    # more batches queued per link than Zenoh's 2, so a loaded machine drops fewer samples
    assert _cfg(s, "transport/link/tx/queue/size/data") == TX_QUEUE_DATA == 8


def test_flags_are_parsed_and_repeatable():
    s = _parse(["--mode", "peer", "--connect", "tcp/10.0.0.1:7447", "--connect", "tcp/10.0.0.2:7447",
                "--listen", "tcp/127.0.0.1:7500", "--namespace", "car2"])
    assert (s.mode, s.connect, s.listen, s.namespace) == (
        "peer", ("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"), ("tcp/127.0.0.1:7500",), "car2",
    )
    assert _cfg(s, "listen/endpoints") == ["tcp/127.0.0.1:7500"]
    assert _cfg(s, "connect/endpoints") == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert _cfg(_parse(["--mode", "router"]), "listen/endpoints") == [DEFAULT_ENDPOINT]
    assert _cfg(_parse(["--mode", "router"]), "connect/endpoints") == []


def test_config_file_is_loaded_and_flags_override_it(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:9"] }, scouting: { multicast: { enabled: true } } }')
    s = _parse(["--zenoh-config", str(f)])
    assert _cfg(s, "mode") == "peer" and _cfg(s, "connect/endpoints") == ["tcp/127.0.0.1:9"]
    assert _cfg(s, "scouting/multicast/enabled") is False  # always off
    assert _cfg(s, "transport/link/tx/queue/size/data") == 2  # the file's (here Zenoh's default), not ours
    s = _parse(["--zenoh-config", str(f), "--mode", "client", "--connect", "tcp/127.0.0.1:8"])
    assert _cfg(s, "mode") == "client" and _cfg(s, "connect/endpoints") == ["tcp/127.0.0.1:8"]
    with pytest.raises(TransportError, match="no such file"):
        _parse(["--zenoh-config", str(tmp_path / "missing.json5")]).zenoh_config()
    (tmp_path / "bad.json5").write_text("{ mode: ")
    with pytest.raises(TransportError, match="bad.json5"):
        _parse(["--zenoh-config", str(tmp_path / "bad.json5")]).zenoh_config()


def test_every_deploy_profile_queues_as_many_batches_as_a_session_without_one():
    for profile in sorted((Path(__file__).resolve().parents[3] / "deploy" / "zenoh").glob("*.json5")):
        cfg = ZenohSettings(config_file=profile).zenoh_config()
        assert json.loads(cfg.get_json("transport/link/tx/queue/size/data")) == TX_QUEUE_DATA, profile.name


def test_run_id_comes_from_the_flag_else_the_environment(monkeypatch):
    monkeypatch.delenv("FCP_RUN_ID", raising=False)
    assert _parse([]).run_id == ""
    monkeypatch.setenv("FCP_RUN_ID", "from-env")
    assert _parse([]).run_id == "from-env"
    assert _parse(["--run-id", "from-flag"]).run_id == "from-flag"
    with pytest.raises(ValidationError, match="run id"):
        _parse(["--run-id", "a/b"])


@pytest.mark.parametrize("kwargs", [{"connect": ("127.0.0.1:7447",)}, {"listen": ("tcp",)}, {"namespace": "a/b"},
                                    {"namespace": "*"}, {"mode": "broker"}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValidationError):
        ZenohSettings(**kwargs)


def test_unreachable_router_is_a_one_line_transport_error():
    with pytest.raises(TransportError) as err:
        open_session(ZenohSettings(connect=("tcp/127.0.0.1:1",)))
    assert "tcp/127.0.0.1:1" in str(err.value) and "\n" not in str(err.value)


