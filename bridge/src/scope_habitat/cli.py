"""The command line: `serve` runs the bridge, `check` only tests that it could, and
`handoff-bench` is the Python side of the frame-handoff benchmark
(:mod:`scope_habitat.handoff_bench`, started by `crates/scope-habitat/benches/handoff.rs`).

Exit codes (the Rust supervisor tells the failures apart by them):

* 0 — stopped cleanly (a `shutdown` request, SIGINT or SIGTERM);
* 1 — an unexpected failure while serving;
* 2 — bad command line or configuration file;
* 3 — `habitat_sim` cannot be imported by this interpreter;
* 4 — the iceoryx2 services cannot be created (e.g. the prefix is served by a live bridge);
* 5 — the interpreter has no iceoryx2 or another version than the one SCOPE-rs is built with
  (:data:`scope_habitat.protocol.ICEORYX2_VERSION`; iceoryx2's shared memory checks the exact
  version, so no other can talk to the Rust side).

Messages go to stderr through `logging`; nothing is written to stdout.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from types import ModuleType
from typing import List, Optional

from .protocol import HABITAT_SIM_VERSION, ICEORYX2_VERSION, iceoryx2_version

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_NO_HABITAT = 3
EXIT_SERVICES = 4
EXIT_ICEORYX2_VERSION = 5

log = logging.getLogger("scope_habitat")


class HabitatImportError(Exception):
    """`habitat_sim` cannot be imported; the message says what to do."""


def iceoryx2_problem() -> Optional[str]:
    """Why this interpreter's iceoryx2 cannot talk to the Rust side (missing, or not exactly
    :data:`ICEORYX2_VERSION`), naming the interpreter and the fix; `None` when it can."""
    found = iceoryx2_version()
    if found == ICEORYX2_VERSION:
        return None
    what = "has no iceoryx2" if found is None else f"has iceoryx2 {found}"
    return (
        f"the Python interpreter {sys.executable} {what}; SCOPE-rs needs exactly iceoryx2 "
        f"{ICEORYX2_VERSION} (its shared memory checks the exact version on both sides): "
        f"`{sys.executable} -m pip install iceoryx2=={ICEORYX2_VERSION}`, or reinstall the "
        "bridge with `pip install ./bridge`, which pins it"
    )


def import_habitat_sim() -> ModuleType:
    """Imports `habitat_sim`, or raises :class:`HabitatImportError` naming this interpreter
    and how to install habitat-sim into its environment."""
    try:
        return importlib.import_module("habitat_sim")
    except Exception as e:  # ImportError, or a broken install failing inside its own import
        raise HabitatImportError(
            f"cannot import habitat_sim in the Python interpreter {sys.executable} "
            f"({type(e).__name__}: {e}). The bridge needs habitat-sim {HABITAT_SIM_VERSION} "
            "installed in this interpreter's environment. habitat-sim is not on PyPI: install "
            f"it with conda (`conda install habitat-sim={HABITAT_SIM_VERSION} withbullet "
            "headless -c conda-forge -c aihabitat`) into the environment that runs the bridge, "
            "then `pip install ./bridge` there, or set world.habitat.python to the interpreter "
            "of an environment that already has habitat-sim."
        ) from e


def _setup_logging(level: str) -> None:
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, level.upper(), logging.INFO),
        format="scope_habitat[%(process)d] %(levelname)s: %(message)s",
    )


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m scope_habitat",
        description="The Python side of the SCOPE-rs habitat-sim bridge.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    serve = sub.add_parser(
        "serve", help="own one habitat_sim.Simulator and serve it over iceoryx2"
    )
    serve.add_argument(
        "--service",
        required=True,
        help="the service prefix P: the bridge serves P/ctl, P/frames, P/ctl/wake, P/ctl/done",
    )
    serve.add_argument("--config", help="a JSON configuration file (see docs/bridge.md)")
    serve.add_argument(
        "--log-level",
        choices=["debug", "info", "warning", "error"],
        help="overrides the configuration's log_level",
    )
    serve.add_argument(
        "--iceoryx2-prefix",
        help="iceoryx2's global file prefix (overrides iceoryx2.prefix; the Rust side's node "
        "must use the same)",
    )
    serve.add_argument(
        "--iceoryx2-root",
        help="iceoryx2's root folder (overrides iceoryx2.root_path; default /tmp/iceoryx2/)",
    )
    serve.add_argument(
        "--parent-pid",
        type=int,
        help="the process that started the bridge: when it is gone (this process is re-parented), "
        "the bridge shuts down as on SIGTERM, so a killed supervisor leaves no bridge behind",
    )
    check = sub.add_parser(
        "check", help="import habitat_sim and iceoryx2, log their versions, and exit"
    )
    check.add_argument("--log-level", choices=["debug", "info", "warning", "error"])
    sub.add_parser(
        "handoff-bench",
        add_help=False,
        help="the Python side of the frame-handoff benchmark (its own options: "
        "`handoff-bench --help`)",
    )
    return p


def _check(level: Optional[str]) -> int:
    _setup_logging(level or "info")
    problem = iceoryx2_problem()
    if problem is not None:
        log.error("%s", problem)
        return EXIT_ICEORYX2_VERSION
    try:
        hs = import_habitat_sim()
    except HabitatImportError as e:
        log.error("%s", e)
        return EXIT_NO_HABITAT
    log.info(
        "habitat_sim %s (%s), iceoryx2 %s, python %s",
        getattr(hs, "__version__", "unknown"),
        getattr(hs, "__file__", "?"),
        iceoryx2_version(),
        sys.executable,
    )
    return EXIT_OK


def _serve(
    service: str,
    config: Optional[str],
    level: Optional[str],
    iox_prefix: Optional[str],
    iox_root: Optional[str],
    parent_pid: Optional[int] = None,
) -> int:
    from dataclasses import replace

    from .settings import ServerSettings, SettingsError

    try:
        settings = ServerSettings.load(config)
        iox = settings.iceoryx2
        if iox_prefix is not None:
            iox = replace(iox, prefix=iox_prefix)
        if iox_root is not None:
            iox = replace(iox, root_path=iox_root)
        settings = replace(settings, iceoryx2=iox)
    except SettingsError as e:
        _setup_logging(level or "info")
        log.error("%s", e)
        return EXIT_USAGE
    _setup_logging(level or settings.log_level)
    if not service or any(c.isspace() for c in service):
        log.error("--service must be a non-empty prefix without whitespace, not %r", service)
        return EXIT_USAGE
    problem = iceoryx2_problem()
    if problem is not None:
        log.error("%s", problem)
        return EXIT_ICEORYX2_VERSION
    try:
        hs = import_habitat_sim()
    except HabitatImportError as e:
        log.error("%s", e)
        return EXIT_NO_HABITAT
    version = getattr(hs, "__version__", "unknown")
    if version != HABITAT_SIM_VERSION:
        log.warning(
            "habitat_sim %s found, the bridge is written for %s", version, HABITAT_SIM_VERSION
        )
    from .server import BridgeServer, StartupError

    if parent_pid is not None and os.getppid() != parent_pid:
        log.error("--parent-pid %d is not this bridge's parent; it is gone already", parent_pid)
        return EXIT_OK
    server = BridgeServer(service, settings, hs, parent_pid=parent_pid)
    try:
        try:
            server.open()
        except StartupError as e:
            log.error("%s", e)
            return EXIT_SERVICES
        server.serve()
        return EXIT_OK
    except Exception:
        log.exception("the bridge failed")
        return EXIT_FAILURE
    finally:
        server.close()


def main(argv: Optional[List[str]] = None) -> int:
    """Runs the command line; returns the exit code."""
    args, rest = _parser().parse_known_args(argv)
    if args.command == "handoff-bench":
        from .handoff_bench import main as handoff_bench

        return handoff_bench(rest)
    if rest:
        _parser().error(f"unrecognized arguments: {' '.join(rest)}")
    if args.command == "check":
        return _check(args.log_level)
    return _serve(
        args.service,
        args.config,
        args.log_level,
        args.iceoryx2_prefix,
        args.iceoryx2_root,
        args.parent_pid,
    )
