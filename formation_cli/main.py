"""The ``formation`` command: one entry point, one module per subcommand.

The launcher imports a subcommand's module only when it runs, so ``formation gcs`` never
loads the SITL and vice versa. Exit codes: 0 success, 1 a run missed its thresholds or an
operation failed, 2 bad input (scenario, arguments, files), 130 interrupted. A closed stdout
(``formation param diff | head``) ends the command quietly with 0: the reader wants no more.
"""

from __future__ import annotations

import argparse
import os
import sys

from formation_cli import (
    cmd_cmd,
    demo_cmd,
    gcs_cmd,
    keys_cmd,
    log_cmd,
    mission_cmd,
    param_cmd,
    sim_cmd,
    sitl_cmd,
)

EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation",
        description="MAVLink SITL and ground station for an event-triggered UAV formation.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sim_cmd.add_parser(sub)
    sitl_cmd.add_parser(sub)
    gcs_cmd.add_parser(sub)
    demo_cmd.add_parser(sub)
    mission_cmd.add_parser(sub)
    param_cmd.add_parser(sub)
    cmd_cmd.add_parser(sub)
    keys_cmd.add_parser(sub)
    log_cmd.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except BrokenPipeError:  # stdout closed by the reader (``| head``): stop quietly
        _silence_stdout()
        return 0
    except KeyboardInterrupt:
        return 130
    except (ValueError, KeyError, OSError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"formation {args.command}: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush does not fail again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    finally:
        os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())
