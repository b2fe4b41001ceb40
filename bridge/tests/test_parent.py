"""A bridge whose supervisor dies stops by itself (`--parent-pid`), cleaning up its iceoryx2
files, so a SIGKILLed `scope eval` leaves no bridge running."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from conftest import STANDIN, IoxEnv, server_config, unique_prefix


def _gone(pid: int) -> bool:
    """Whether `pid` has exited (a zombie nobody reaped counts as exited)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("State:"):
                    return "Z" in line.split(":", 1)[1]
    except FileNotFoundError:
        return True
    return False


def test_a_bridge_stops_when_its_parent_is_gone(tmp_path: Path, iox_env: IoxEnv) -> None:
    prefix = unique_prefix("orphan")
    cfg = server_config(iox_env, tmp_path / "c.json")
    log = tmp_path / "bridge.log"
    # The supervisor: starts the bridge as its child with --parent-pid, then dies at once
    # without stopping it (as a SIGKILLed `scope eval` would).
    supervisor = (
        "import os, subprocess, sys\n"
        "log = open(sys.argv[1], 'wb')\n"
        "p = subprocess.Popen([sys.executable, '-m', 'scope_habitat', 'serve', '--service', "
        "sys.argv[2], '--config', sys.argv[3], '--iceoryx2-prefix', sys.argv[4], "
        "'--parent-pid', str(os.getpid())], stdout=log, stderr=subprocess.STDOUT)\n"
        "print(p.pid, flush=True)\n"
        "import time; time.sleep(2.0)\n"
        "os._exit(0)\n"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = str(STANDIN)
    out = subprocess.run(
        [sys.executable, "-c", supervisor, str(log), prefix, str(cfg), iox_env.prefix],
        env=env,
        capture_output=True,
        timeout=60,
        check=True,
    )
    bridge_pid = int(out.stdout.decode().strip())
    deadline = time.monotonic() + 20.0
    while not _gone(bridge_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    text = log.read_text(errors="replace")
    assert _gone(bridge_pid), f"the orphaned bridge still runs; its log:\n{text}"
    assert "is gone; shutting down" in text, text
    left = iox_env.wait_clean()
    assert left == [], f"left after the orphaned bridge stopped: {left}"


def test_a_parent_pid_that_is_not_the_parent_exits_at_once(tmp_path: Path, iox_env: IoxEnv) -> None:
    cfg = server_config(iox_env, tmp_path / "c.json")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(STANDIN)
    # pid 1 is never this test's child process's parent.
    proc = subprocess.run(
        [sys.executable, "-m", "scope_habitat", "serve", "--service", unique_prefix("wrongparent"),
         "--config", str(cfg), "--iceoryx2-prefix", iox_env.prefix, "--parent-pid", "1"],
        env=env,
        capture_output=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr.decode()
    assert "it is gone already" in proc.stderr.decode()
