"""The server process's life: start-up failures, signals, shutdown, and what it leaves behind."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any, Dict

import pytest

from conftest import Bridge, IoxEnv, connect, server_config, spawn, unique_prefix
from scope_habitat import cli
from scope_habitat.cli import EXIT_ICEORYX2_VERSION, EXIT_NO_HABITAT, EXIT_SERVICES, EXIT_USAGE


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_bridge_cleanly(bridge_factory: Any, scene_files: Dict[str, str], sig: int) -> None:
    b: Bridge = bridge_factory()
    b.client.load_scene({"scene": scene_files["scene"], "semantic": "on"})
    with b.client.render([1.0, 0.0, 3.0], yaw_rad=0.0) as f:
        assert f.header.width == 33
    b.client.close()
    b.proc.send_signal(sig)
    assert b.proc.wait(timeout=20) == 0, b.log()
    assert "shutting down" in b.log()
    # The fixture then checks that no iceoryx2 file of the session is left.


def test_a_shutdown_request_stops_the_bridge(bridge_factory: Any) -> None:
    b: Bridge = bridge_factory()
    b.client.shutdown()
    assert b.proc.wait(timeout=20) == 0, b.log()
    b.client.close()


def test_missing_habitat_sim_exits_with_a_clear_message(tmp_path: Path, iox_env: IoxEnv) -> None:
    log_path = tmp_path / "bridge.log"
    proc = spawn(
        unique_prefix("nohabitat"),
        server_config(iox_env, tmp_path / "c.json"),
        log_path,
        standin=False,
        iox_prefix=iox_env.prefix,
    )
    assert proc.wait(timeout=60) == EXIT_NO_HABITAT
    log = log_path.read_text()
    assert "cannot import habitat_sim" in log
    assert sys.executable in log, "the message names the interpreter"
    assert "conda install habitat-sim=0.2.5" in log
    assert iox_env.wait_clean() == []


def test_another_iceoryx2_is_refused_before_anything_starts(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    assert cli.iceoryx2_problem() is None, "this venv has exactly the pinned iceoryx2"
    monkeypatch.setattr(cli, "iceoryx2_version", lambda: "0.9.3")
    problem = cli.iceoryx2_problem()
    assert problem is not None and "iceoryx2 0.9.3" in problem and "iceoryx2==0.10.0" in problem
    assert sys.executable in problem, "the message names the interpreter"
    assert cli.main(["serve", "--service", unique_prefix("oldiox")]) == EXIT_ICEORYX2_VERSION
    assert cli.main(["check"]) == EXIT_ICEORYX2_VERSION
    monkeypatch.setattr(cli, "iceoryx2_version", lambda: None)
    assert "has no iceoryx2" in (cli.iceoryx2_problem() or "")
    # (`tests/habitat.rs` runs the same refusal end to end with a real iceoryx2 0.9.3.)


def test_check_reports_a_missing_habitat_sim(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "scope_habitat", "check"],
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": ""},
        capture_output=True,
        timeout=60,
    )
    assert out.returncode == EXIT_NO_HABITAT
    assert out.stdout == b""
    assert b"cannot import habitat_sim" in out.stderr


def test_a_bad_configuration_is_a_usage_error(tmp_path: Path, iox_env: IoxEnv) -> None:
    cfg = tmp_path / "bad.json"
    cfg.write_text(json.dumps({"frames": {"max_width": 64, "colour": 3}}))
    log_path = tmp_path / "bridge.log"
    proc = spawn(unique_prefix("badcfg"), cfg, log_path, iox_prefix=iox_env.prefix)
    assert proc.wait(timeout=60) == EXIT_USAGE
    assert "unknown field(s) colour" in log_path.read_text()
    missing = spawn(unique_prefix("nocfg"), tmp_path / "absent.json", log_path, iox_prefix=iox_env.prefix)
    assert missing.wait(timeout=60) == EXIT_USAGE
    assert "absent.json" in log_path.read_text()


def test_a_prefix_in_use_is_refused(bridge_factory: Any, tmp_path: Path, iox_env: IoxEnv) -> None:
    b: Bridge = bridge_factory()
    log_path = tmp_path / "second.log"
    second = spawn(
        b.prefix, server_config(iox_env, tmp_path / "c2.json"), log_path, iox_prefix=iox_env.prefix
    )
    assert second.wait(timeout=60) == EXIT_SERVICES
    assert "another bridge" in log_path.read_text()
    assert b.client.hello()["pid"] == b.proc.pid, "the first bridge is untouched"


def test_the_prefix_of_a_killed_bridge_can_be_served_again(tmp_path: Path, iox_env: IoxEnv) -> None:
    prefix = unique_prefix("killed")
    cfg = server_config(iox_env, tmp_path / "c.json")
    first_log = tmp_path / "first.log"
    first = spawn(prefix, cfg, first_log, iox_prefix=iox_env.prefix)
    try:
        client = connect(prefix, iox_env, first, first_log)
        assert client.hello()["pid"] == first.pid
        client.close()
    finally:
        first.kill()  # SIGKILL: nothing is cleaned up by the bridge itself
        first.wait(timeout=20)
    assert iox_env.leftovers(), "a killed bridge leaves its iceoryx2 files"
    second_log = tmp_path / "second.log"
    second = spawn(prefix, cfg, second_log, iox_prefix=iox_env.prefix)
    client = connect(prefix, iox_env, second, second_log)
    try:
        assert client.hello()["pid"] == second.pid, second_log.read_text()
        client.shutdown()
        assert second.wait(timeout=20) == 0, second_log.read_text()
    finally:
        if second.poll() is None:
            second.kill()
            second.wait()
        client.close()
    left = iox_env.wait_clean()
    assert left == [], f"left after the dead bridge's clean-up: {left}"


def test_an_invalid_iceoryx2_prefix_is_a_start_up_error(tmp_path: Path, iox_env: IoxEnv) -> None:
    log_path = tmp_path / "bridge.log"
    proc = spawn(
        unique_prefix("badiox"), server_config(iox_env, tmp_path / "c.json"), log_path,
        iox_prefix="bad/prefix",
    )
    assert proc.wait(timeout=60) == EXIT_SERVICES
    assert "cannot create the iceoryx2 node" in log_path.read_text()


def test_a_client_waits_for_the_server_port_not_just_the_service(iox_env: IoxEnv) -> None:
    """`P/ctl` exists a moment before the server's port: a request sent then reaches nobody,
    so the client waits until the service has a server."""
    import ctypes

    import iceoryx2 as iox2

    from scope_habitat.client import BridgeClient, BridgeTimeout
    from scope_habitat.iox import make_config, make_node
    from scope_habitat.protocol import RequestHeader, ResponseHeader, ctl_service

    prefix = unique_prefix("noserver")
    node = make_node(make_config(iox_env.root, iox_env.prefix), "test/half-started-bridge")
    service = (
        node.service_builder(iox2.ServiceName.new(ctl_service(prefix)))
        .request_response(iox2.Slice[ctypes.c_uint8], iox2.Slice[ctypes.c_uint8])
        .request_header(RequestHeader)
        .response_header(ResponseHeader)
        .request_payload_alignment(iox2.Alignment.new(8))
        .response_payload_alignment(iox2.Alignment.new(8))
        .create()
    )
    try:
        with pytest.raises(BridgeTimeout, match="has no server"):
            BridgeClient(
                prefix, connect_timeout=0.3, iceoryx2_root=iox_env.root, iceoryx2_prefix=iox_env.prefix
            )
    finally:
        del service
        del node
        import gc

        gc.collect()
    assert iox_env.wait_clean() == []
