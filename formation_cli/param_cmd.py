"""``formation param get|set|save|load|diff``: the parameter protocol against the fleet."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from formation_cli.operator_common import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_OK,
    connection_parent,
    report,
    run_async,
    selected,
    with_operator,
)

EPILOG = (
    "Files: MAVProxy's NAME VALUE (.parm, any other name) or QGroundControl's tab format "
    "(.params); both are read. Exit codes: 0 every vehicle ok, 1 some vehicle failed, 2 bad "
    "input (nothing is set). See docs/operator.md."
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "param",
        help="read, set, save, load and compare vehicle parameters",
        description="The MAVLink parameter protocol: full downloads with re-requests of "
        "missing indices, sets verified from the vehicle's echo.",
        epilog=EPILOG,
    )
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    get = actions.add_parser(
        "get",
        parents=[connection_parent("all")],
        help="print parameters (all of them without NAME)",
        epilog=EPILOG,
    )
    get.add_argument("names", nargs="*", metavar="NAME", help="parameter ids (none: all)")
    get.set_defaults(func=run_get)
    set_ = actions.add_parser(
        "set", parents=[connection_parent("all")], help="set one parameter", epilog=EPILOG
    )
    set_.add_argument("name", metavar="NAME", help="parameter id, e.g. FORM_K1")
    set_.add_argument("value", type=float, metavar="VALUE", help="the new value")
    set_.set_defaults(func=run_set)
    save = actions.add_parser(
        "save",
        parents=[connection_parent("1")],
        help="download every parameter to a file",
        description="With several vehicles FILE must contain {sysid}.",
        epilog=EPILOG,
    )
    save.add_argument(
        "file", metavar="FILE", help="file to write (.params: QGC format; {sysid} per vehicle)"
    )
    save.add_argument(
        "--format", choices=("mavproxy", "qgc"), help="default: qgc for .params, else mavproxy"
    )
    save.set_defaults(func=run_save)
    load = actions.add_parser(
        "load",
        parents=[connection_parent("all")],
        help="set the parameters of a file (only those that differ)",
        description="FILE is checked first (names, numbers, ranges of the control table); "
        "then every name must exist on every selected vehicle, else nothing is set.",
        epilog=EPILOG,
    )
    load.add_argument("file", type=Path, metavar="FILE", help="MAVProxy or QGC parameter file")
    load.set_defaults(func=run_load)
    diff = actions.add_parser(
        "diff",
        parents=[connection_parent("1")],
        help="parameters that differ from the defaults (or from a file)",
        description="Without --against: the factory defaults of the control table "
        "(firmware_model.params, paper scale); the FC's own parameters are listed as having "
        "no known default. With --against FILE: that file's values.",
        epilog=EPILOG,
    )
    diff.add_argument("--against", type=Path, metavar="FILE", help="reference parameter file")
    diff.set_defaults(func=run_diff)


def _bad(message: str) -> int:
    print(f"formation param: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _fmt(value: float) -> str:
    return f"{value:.9g}"


async def _fetch(op, k: int) -> dict[str, float] | None:
    from gcs.operator import OperatorError

    try:
        return await op.fetch_params(k)
    except OperatorError as exc:
        print(f"vehicle {k}: FAILED: {exc}", file=sys.stderr)
        return None


def run_get(args: argparse.Namespace) -> int:
    from gcs.operator.param_client import check_param_name

    try:
        sysids = selected(args)
        for name in args.names:
            check_param_name(name)
    except ValueError as exc:
        return _bad(str(exc))

    async def body(op) -> int:
        from gcs.operator import OperatorError

        code = EXIT_OK
        for k in sysids:
            if not args.names:
                values = await _fetch(op, k)
                if values is None:
                    code = EXIT_FAILED
                    continue
                for name, value in values.items():
                    print(f"{k}\t{name}\t{_fmt(value)}")
                continue
            for name in args.names:
                try:
                    print(f"{k}\t{name}\t{_fmt(await op.get_param(k, name))}")
                except OperatorError as exc:
                    print(f"vehicle {k}: FAILED: {exc}", file=sys.stderr)
                    code = EXIT_FAILED
        return code

    return run_async(with_operator(args, body))


async def _refusal(op, sysids: list[int], name: str, value: float) -> str | None:
    """Why ``value`` cannot be set on one of ``sysids`` (its type there), or None; vehicles
    that do not answer are left to the set, which reports them."""
    import asyncio

    from gcs.operator import OperatorError
    from gcs.operator.param_client import wire_value

    types = await asyncio.gather(
        *(op.params.param_type(k, name) for k in sysids), return_exceptions=True
    )
    for k, ptype in zip(sysids, types, strict=True):
        if isinstance(ptype, OperatorError):
            continue
        if isinstance(ptype, BaseException):
            raise ptype
        try:
            wire_value(name, value, ptype)
        except ValueError as exc:
            kept = op.params.known(k).values.get(name)
            keeps = "its value" if kept is None else _fmt(kept)
            return f"vehicle {k}: {exc}; nothing is set (vehicle {k} keeps {keeps})"
    return None


def run_set(args: argparse.Namespace) -> int:
    from gcs.operator.param_client import check_param_name, wire_value

    try:
        sysids = selected(args)
        check_param_name(args.name)
        wire_value(args.name, args.value, None)
    except ValueError as exc:
        return _bad(str(exc))

    async def body(op) -> int:
        refusal = await _refusal(op, sysids, args.name, args.value)
        if refusal is not None:
            return _bad(refusal)
        return report(await op.set_param(sysids, args.name, args.value), f"param set {args.name}")

    return run_async(with_operator(args, body))


def run_save(args: argparse.Namespace) -> int:
    from gcs.operator.param_files import write_param_file

    try:
        sysids = selected(args)
    except ValueError as exc:
        return _bad(str(exc))
    if len(sysids) > 1 and "{sysid}" not in args.file:
        return _bad("FILE must contain {sysid} when several vehicles are selected")

    async def body(op) -> int:
        code = EXIT_OK
        for k in sysids:
            values = await _fetch(op, k)
            if values is None:
                code = EXIT_FAILED
                continue
            path = Path(args.file.replace("{sysid}", str(k)))
            fmt = write_param_file(path, values, op.params.known(k).types, k, args.format)
            print(f"vehicle {k}: ok: {len(values)} parameters -> {path} ({fmt})", file=sys.stderr)
        return code

    return run_async(with_operator(args, body))


def run_load(args: argparse.Namespace) -> int:
    from gcs.operator.param_files import ParamFileError, read_param_file

    try:
        sysids = selected(args)
        entries = read_param_file(args.file)
    except (ParamFileError, ValueError) as exc:
        return _bad(str(exc))

    async def body(op) -> int:
        from gcs.operator.param_client import f32, wire_value
        from gcs.operator.results import ParamSetResult

        current: dict[int, dict[str, float]] = {}
        for k in sysids:
            values = await _fetch(op, k)
            if values is None:
                return EXIT_FAILED
            unknown = [e for e in entries if e.name not in values]
            if unknown:
                e = unknown[0]
                return _bad(f"{args.file}:{e.line}: {e.name} is not a parameter of vehicle {k}")
            types = op.params.known(k).types
            for e in entries:
                try:
                    wire_value(e.name, e.value, types.get(e.name))
                except ValueError as exc:
                    return _bad(f"{args.file}:{e.line}: {exc} (vehicle {k}); nothing is set")
            current[k] = values
        results: dict[int, ParamSetResult] = {}
        for k in sysids:
            changed, failed = 0, []
            for e in entries:
                if f32(current[k][e.name]) == f32(e.value):
                    continue
                r = await op.params.set(k, e.name, e.value)
                changed += r.ok
                if not r.ok:
                    failed.append(f"{e.name} (line {e.line}): {r.detail}")
            detail = f"{changed} changed, {len(entries) - changed - len(failed)} already equal"
            if failed:
                detail += "; failed: " + "; ".join(failed)
            results[k] = ParamSetResult(not failed, None, detail)
        return report(results, f"param load {args.file}")

    return run_async(with_operator(args, body))


def run_diff(args: argparse.Namespace) -> int:
    from gcs.operator.param_files import (
        ParamFileError,
        diff_params,
        firmware_defaults,
        read_param_file,
    )

    try:
        sysids = selected(args)
        if args.against is not None:
            reference = {e.name: e.value for e in read_param_file(args.against)}
            label = str(args.against)
        else:
            reference, label = firmware_defaults(), "defaults"
    except (ParamFileError, ValueError) as exc:
        return _bad(str(exc))

    async def body(op) -> int:
        code = EXIT_OK
        for k in sysids:
            values = await _fetch(op, k)
            if values is None:
                code = EXIT_FAILED
                continue
            diffs = diff_params(values, reference)
            print(f"# vehicle {k}: {len(diffs)} of {len(values)} differ from {label}")
            for d in diffs:
                missing = "(not in the file)" if args.against else "(no default known)"
                ref = missing if d.reference is None else _fmt(d.reference)
                print(f"{d.name:<16} {_fmt(d.value):>14}  {label}: {ref}")
        return code

    return run_async(with_operator(args, body))
