"""Fixtures: an isolated iceoryx2 root, stand-in scenes and bridge server processes.

Every server runs as a subprocess (`python -m scope_habitat serve`) with the stand-in
`habitat_sim` on its `PYTHONPATH` and its own service prefix, under an iceoryx2 root folder and
file prefix of this test session only, so the leftover check after each test can demand that no
iceoryx2 file of the session remains (iceoryx2's one per-prefix global management segment,
which it keeps by design, is removed when the session ends).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional

import pytest

from scope_habitat.client import BridgeClient

HERE = Path(__file__).resolve().parent
STANDIN = HERE / "standin"
sys.path.insert(0, str(HERE))

import scenes  # noqa: E402

SHM = Path("/dev/shm")


@dataclass
class IoxEnv:
    """The session's iceoryx2 root folder and file prefix."""

    root: str
    prefix: str

    def leftovers(self) -> List[str]:
        """Files iceoryx2 left under the session's root and prefix (the global management
        segment excepted)."""
        found: List[str] = []
        for sub in ("nodes", "services"):
            base = Path(self.root) / sub
            if base.exists():
                found += [str(p) for p in base.rglob("*") if not p.name.endswith("global_mgmt")]
        if SHM.exists():
            found += [
                str(p)
                for p in SHM.iterdir()
                if p.name.startswith(self.prefix) and not p.name.endswith("global_mgmt")
            ]
        return sorted(found)

    def wait_clean(self, timeout: float = 5.0) -> List[str]:
        deadline = time.monotonic() + timeout
        while True:
            left = self.leftovers()
            if not left or time.monotonic() > deadline:
                return left
            time.sleep(0.05)


@pytest.fixture(scope="session")
def iox_env() -> Iterator[IoxEnv]:
    root = tempfile.mkdtemp(prefix="scope_habitat_iox_")
    env = IoxEnv(root=root + "/", prefix=f"sht{os.getpid()}_")
    yield env
    if SHM.exists():
        for p in SHM.iterdir():
            if p.name.startswith(env.prefix):
                p.unlink()
    shutil.rmtree(root, ignore_errors=True)


@pytest.fixture()
def scene_files(tmp_path: Path) -> Dict[str, str]:
    """The test room with its semantic files."""
    return scenes.write_scene(str(tmp_path / "scenes"), semantic=True)


def unique_prefix(name: str) -> str:
    safe = "".join(c if c.isalnum() else "_" for c in name)[:40]
    return f"scope-test/{os.getpid()}/{safe}/{uuid.uuid4().hex[:8]}"


@dataclass
class Bridge:
    """A running bridge server and a client connected to it."""

    prefix: str
    proc: "subprocess.Popen[bytes]"
    client: BridgeClient
    log_path: Path
    env: IoxEnv
    extra_clients: List[BridgeClient] = field(default_factory=list)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self, expect_code: Optional[int] = 0, timeout: float = 20.0) -> int:
        """Stops the server (shutdown request when it still runs), closes the clients and
        returns the exit code."""
        if self.proc.poll() is None:
            try:
                self.client.shutdown()
            except Exception:
                self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        for c in [self.client] + self.extra_clients:
            c.close()
        if expect_code is not None:
            assert code == expect_code, f"bridge exited with {code}; its log:\n{self.log()}"
        return code


def server_config(env: IoxEnv, path: Path, **overrides: Any) -> Path:
    cfg: Dict[str, Any] = {
        "defaults": {"sensor": {"width": 33, "height": 25, "hfov_deg": 90.0}},
        "frames": {"max_width": 64, "max_height": 64},
        "ctl": {"poll_interval_ms": 5},
        "iceoryx2": {"root_path": env.root},
        "log_level": "debug",
    }
    for k, v in overrides.items():
        cfg[k] = v
    path.write_text(json.dumps(cfg))
    return path


def spawn(
    prefix: str,
    config: Optional[Path],
    log_path: Path,
    *,
    standin: bool = True,
    iox_prefix: Optional[str] = None,
) -> "subprocess.Popen[bytes]":
    """Starts `python -m scope_habitat serve`; the iceoryx2 file prefix is given on the command
    line (as the Rust supervisor does), the rest in the configuration file."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(STANDIN) if standin else ""
    env.pop("IOX2_LOG_LEVEL", None)
    args = [sys.executable, "-m", "scope_habitat", "serve", "--service", prefix]
    if config is not None:
        args += ["--config", str(config)]
    if iox_prefix is not None:
        args += ["--iceoryx2-prefix", iox_prefix]
    log = open(log_path, "wb")
    try:
        proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env)
    finally:
        log.close()
    _SPAWNED.append(proc)
    return proc


#: Every server a test started; whatever still runs when the test ends is killed.
_SPAWNED: List["subprocess.Popen[bytes]"] = []


@pytest.fixture(autouse=True)
def _no_stray_servers() -> Iterator[None]:
    yield
    while _SPAWNED:
        proc = _SPAWNED.pop()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def connect(prefix: str, env: IoxEnv, proc: "subprocess.Popen[bytes]", log_path: Path) -> BridgeClient:
    try:
        return BridgeClient(
            prefix,
            connect_timeout=20.0,
            request_timeout=20.0,
            iceoryx2_root=env.root,
            iceoryx2_prefix=env.prefix,
        )
    except Exception:
        proc.kill()
        proc.wait()
        raise AssertionError(
            f"could not connect to the bridge; its log:\n{log_path.read_text(errors='replace')}"
        )


@pytest.fixture()
def bridge_factory(
    request: pytest.FixtureRequest, tmp_path: Path, iox_env: IoxEnv
) -> Iterator[Any]:
    """Starts bridges for one test; at the end stops those still running and checks that no
    iceoryx2 file is left."""
    started: List[Bridge] = []

    def start(**config_overrides: Any) -> Bridge:
        n = len(started)
        prefix = unique_prefix(request.node.name)
        cfg = server_config(iox_env, tmp_path / f"bridge{n}.json", **config_overrides)
        log_path = tmp_path / f"bridge{n}.log"
        proc = spawn(prefix, cfg, log_path, iox_prefix=iox_env.prefix)
        client = connect(prefix, iox_env, proc, log_path)  # kills the server if it fails
        b = Bridge(prefix=prefix, proc=proc, client=client, log_path=log_path, env=iox_env)
        started.append(b)
        return b

    yield start
    for b in started:
        if b.proc.poll() is None or b.client.node is not None:
            b.stop(expect_code=None)
    left = iox_env.wait_clean()
    owners = [Path(p).read_text(errors="replace")[:200] for p in left if p.endswith("node.details")]
    assert not left, f"iceoryx2 files left behind: {left}; their nodes: {owners}"


@pytest.fixture()
def bridge(bridge_factory: Any) -> Bridge:
    """One bridge server with a connected client."""
    b: Bridge = bridge_factory()
    return b
