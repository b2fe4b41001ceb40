"""iceoryx2 plumbing shared by the server and the client: configuration, nodes, versions.

iceoryx2 keeps its files under `root_path` (default `/tmp/iceoryx2/`) and names its shared
memory with `prefix` (default `iox2_`); two processes see each other's services only when both
agree on these, so the server and every client must be given the same values (the Rust side
uses iceoryx2's defaults unless configured otherwise).
"""

from __future__ import annotations

import functools
import logging
from typing import Any, Optional

import iceoryx2 as iox2

log = logging.getLogger("scope_habitat.iox")

_LOG_LEVEL_SET = False


def quiet_iceoryx2() -> None:
    """Keeps iceoryx2's own logger at warnings unless `IOX2_LOG_LEVEL` says otherwise (it
    otherwise reports at start-up that it found no config file)."""
    global _LOG_LEVEL_SET
    if not _LOG_LEVEL_SET:
        iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
        _LOG_LEVEL_SET = True


def make_config(root_path: Optional[str] = None, prefix: Optional[str] = None) -> Any:
    """An iceoryx2 `Config`: iceoryx2's defaults with `root_path` and `prefix` replaced."""
    quiet_iceoryx2()
    cfg = iox2.config.default()
    if root_path is not None:
        root = root_path if root_path.endswith("/") else root_path + "/"
        cfg.global_cfg.root_path = iox2.Path.new(root)
    if prefix is not None:
        cfg.global_cfg.prefix = iox2.FileName.new(prefix)
    return cfg


def make_node(config: Any, name: str) -> Any:
    """A node under `config`, named `name` (cut to iceoryx2's 128-byte limit), that handles
    SIGINT/SIGTERM itself: its waits report a termination request instead of raising."""
    node_name = name.encode("utf-8")[:128].decode("utf-8", "ignore")
    return (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new(node_name))
        .config(config)
        .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
        .create(iox2.ServiceType.Ipc)
    )


@functools.lru_cache(maxsize=1)
def service_name(name: str) -> Any:
    """An iceoryx2 `ServiceName`."""
    return iox2.ServiceName.new(name)
