"""The command line: ``wgps <command> [options]`` (also ``python -m wgps <command>``).

Each command is a module of this package, named in :data:`COMMANDS` and imported only when it runs, so
``wgps --help`` loads neither Warp nor torch. A command module has

- a docstring whose first line is the command's help line and whose next paragraph is its exact
  ``wgps <command> ...`` usage line (``--help`` prints the whole docstring);
- ``SHARED``: the shared flags it takes, flag -> default (see :data:`SHARED_FLAGS`; ``--verbose`` is
  always there). A command changes a shared flag's default here; it never declares one itself;
- ``OVERRIDES = True`` if it takes config overrides ``--section.key VALUE`` (``args.overrides``, as
  ``section.key=value`` strings); ``USES_WARP = False`` if it never loads Warp;
- ``add_arguments(parser)`` for its own flags and ``run(args) -> int`` (the exit status);
- or, instead of the last two, ``TARGETS`` (target -> module, each such a module): ``wgps bench world``.

A :class:`~wgps.errors.WgpsError` ends a command with one ``error:`` line and status 2. Without
``--verbose``, Warp's module-load lines are silenced before Warp initialises and Ray's worker output
stays in Ray's log files (commands pass ``args.verbose`` on to :class:`wgps.workers.Pool`).
"""

from __future__ import annotations

import argparse
import ast
import difflib
import importlib
import importlib.util
import os
import signal
import sys
from pathlib import Path

from wgps.config import split_cli_overrides
from wgps.cores import default_workers
from wgps.errors import Terminated, WgpsError

#: command -> module (in the order ``wgps --help`` lists them)
COMMANDS = {
    "train": "wgps.cli.train",
    "evaluate": "wgps.cli.evaluate",
    "demo": "wgps.cli.demo",
    "study": "wgps.cli.study",
    "vision": "wgps.cli.vision",
    "inspect": "wgps.cli.inspect",
    "scenes": "wgps.cli.scenes",
    "parts": "wgps.cli.parts",
    "grasp-table": "wgps.cli.grasp_table",
    "reach-profile": "wgps.cli.reach_profile",
    "paired": "wgps.cli.paired",
    "export-policy": "wgps.cli.export_policy",
    "compare-dynamics": "wgps.cli.compare_dynamics",
    "bench": "wgps.cli.bench",
    "check-device": "wgps.cli.check_device",
    "config": "wgps.cli.config",
}

#: The shared flags: name -> (option, metavar, help). Commands pick them (and their defaults) in ``SHARED``.
SHARED_FLAGS = {
    "config": ("--config", "TOML", "configuration file"),
    "seed": ("--seed", "N", "random seed"),
    "out": ("--out", "PATH", "where the outputs go"),
    "workers": (
        "--workers",
        "N",
        "processes that run the jobs (Ray actors; 1: in this process; the results are the same for any number)",
    ),
    "ray_address": (
        "--ray-address",
        "ADDRESS",
        "join the Ray cluster at this address (`ray start --head` prints it) instead of starting a local Ray",
    ),
    "smoke": ("--smoke", None, "a tiny run that checks its outputs are finite (exit 1 if not): for tests"),
}

#: What a default of None means, per shared flag.
_NONE_DEFAULT = {
    "config": "the built-in defaults",
    "seed": "the config's seed",
    "out": "see above",
    "workers": "one per core",
    "ray_address": "a local Ray",
}


def shared_parser(shared: dict) -> argparse.ArgumentParser:
    """A parent parser with the shared flags ``shared`` names (flag -> default), and ``--verbose``."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("shared options")
    for name, default in shared.items():
        option, metavar, text = SHARED_FLAGS[name]
        if name == "smoke":
            g.add_argument(option, action="store_true", help=text)
            continue
        if name == "workers" and default is None:
            default = default_workers()
            text += f"; default one per core ({default})"
        elif default is None or default == "":
            text += f" (default: {_NONE_DEFAULT[name]})"
        else:
            text += " (default: %(default)s)"
        kind = {"seed": int, "workers": int, "out": Path}.get(name, str)
        g.add_argument(option, metavar=metavar, type=kind, default=default, help=text)
    g.add_argument("--verbose", action="store_true", help="show Warp's module loads and Ray's worker output")
    return p


OVERRIDES_EPILOG = "Any config key can be set on the command line: --section.key VALUE (the keys: wgps config)."


def _parser(prog: str, module) -> argparse.ArgumentParser:
    """The parser of one command module (or of its targets)."""
    targets = getattr(module, "TARGETS", None)
    if targets:
        parser = argparse.ArgumentParser(
            prog=prog, description=module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
        )
        sub = parser.add_subparsers(title="targets", dest="target", metavar="TARGET", required=True)
        for name, path in targets.items():
            target = importlib.import_module(path)
            _command(sub.add_parser(name, help=_first_line(target.__doc__), **_command_options(target)), target)
        return parser
    return _command(argparse.ArgumentParser(prog=prog, **_command_options(module)), module)


def _command_options(module) -> dict:
    """The parser options of one command (or bench target) module: its docstring, the shared flags it takes."""
    return {
        "description": module.__doc__,
        "formatter_class": argparse.RawDescriptionHelpFormatter,
        "parents": [shared_parser(getattr(module, "SHARED", {}))],
        "epilog": OVERRIDES_EPILOG if getattr(module, "OVERRIDES", False) else None,
    }


def _command(parser: argparse.ArgumentParser, module) -> argparse.ArgumentParser:
    """``parser`` with ``module``'s own arguments, dispatching to it."""
    module.add_arguments(parser)
    parser.set_defaults(_module=module)
    return parser


def _first_line(doc: str | None) -> str:
    return (doc or "").strip().splitlines()[0] if doc and doc.strip() else ""


def help_line(command: str) -> str:
    """The first line of a command module's docstring, read from its source (the module is not imported)."""
    spec = importlib.util.find_spec(COMMANDS[command])
    source = Path(spec.origin).read_text()
    return _first_line(ast.get_docstring(ast.parse(source)))


def command_table() -> str:
    width = max(map(len, COMMANDS)) + 2
    return "\n".join(f"  {name:<{width}}{help_line(name)}" for name in COMMANDS)


def usage() -> str:
    return (
        "usage: wgps <command> [options]   (wgps <command> --help: its options)\n\n"
        f"commands:\n{command_table()}\n\n"
        "shared options, where a command takes them: --config, --seed, --out, --verbose (and --workers,\n"
        "--ray-address where a command runs workers); config overrides --section.key VALUE for the commands\n"
        "that take a config (the keys: wgps config)."
    )


def quiet_warp() -> None:
    """Silence Warp's module-load lines (set before Warp initialises, which it does on first use)."""
    # deferred: Warp loads only when a command runs, never for `wgps --help`
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    # Warp's native library writes its CUDA-driver warning on a machine without a GPU straight to file
    # descriptor 2, past Python's streams: initialise with it pointed at /dev/null. Initialisation errors
    # still raise.
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def main(argv: list[str] | None = None) -> int:
    """Run ``wgps`` with ``argv`` (default: the process's arguments); the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print(usage(), file=sys.stderr)
        return 2
    if argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        close = difflib.get_close_matches(name, list(COMMANDS), n=1)
        hint = f"did you mean {close[0]!r}?" if close else f"commands: {', '.join(COMMANDS)}"
        print(f"wgps: unknown command {name!r} ({hint})", file=sys.stderr)
        return 2
    install_stop_handlers()
    try:
        rest, overrides = split_cli_overrides(rest)
        parser = _parser(f"wgps {name}", importlib.import_module(COMMANDS[name]))
        try:
            args = parser.parse_args(rest)
        except SystemExit as exc:  # --help, or a usage error (argparse printed it)
            return exc.code if isinstance(exc.code, int) else 2
        module = args._module
        if overrides and not getattr(module, "OVERRIDES", False):
            raise WgpsError(f"wgps {name} takes no config overrides (got --{overrides[0].split('=', 1)[0]})")
        args.overrides = overrides
        if not args.verbose and getattr(module, "USES_WARP", True):
            quiet_warp()
        return int(module.run(args) or 0)
    except WgpsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Terminated as exc:
        print(f"terminated ({signal.Signals(exc.signum).name})", file=sys.stderr)
        # Every finally has run (the workers are stopped, files are whole); the interpreter's own teardown
        # can abort while a library's threads (Ray's) are still finishing, so it is skipped.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(128 + exc.signum)
    except BrokenPipeError:  # the reader went away (`wgps inspect ... | head`): nothing of ours failed
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a path the system refused (not a folder, no permission, no space) that no check named
        where = f" {exc.filename}" if exc.filename else ""
        print(f"error: cannot use{where}: {exc.strerror or exc}; check the path and its permissions", file=sys.stderr)
        return 2


def _stop(signum, frame) -> None:
    raise Terminated(signum)


def install_stop_handlers() -> None:
    """SIGTERM and SIGHUP raise :class:`~wgps.errors.Terminated` (in the main thread), so every ``finally``
    runs: the Ray workers a run started are stopped with it (:meth:`wgps.workers.Pool.close`)."""
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _stop)


def alias(command: str) -> None:
    """``python -m wgps.<command>`` (the old entry points): ``wgps <command>`` with this process's arguments."""
    sys.exit(main([command, *sys.argv[1:]]))
