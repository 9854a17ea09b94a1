"""``formation mission upload|download|clear``: the mission protocol against the fleet."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from formation_cli.arg_types import integer
from formation_cli.operator_common import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_OK,
    FleetProgress,
    connection_parent,
    report,
    run_async,
    selected,
    with_operator,
)

EPILOG = (
    "Files: .toml = formation mission (ellipse, altitude, speed, lanes, slots, failsafe; "
    "each vehicle gets its own items), .waypoints/.txt/.mission/.wpl = QGC WPL 110 and "
    ".plan = QGroundControl plan (the same items to every selected vehicle). Exit codes: 0 "
    "every vehicle ok, 1 some vehicle failed, 2 bad input (nothing sent). See docs/operator.md."
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mission",
        help="upload, download or clear missions on the vehicles",
        description="Mission transfers over the MAVLink mission protocol (MISSION_ITEM_INT).",
        epilog=EPILOG,
    )
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    up = actions.add_parser(
        "upload",
        parents=[connection_parent("all")],
        help="upload a mission file to the selected vehicles",
        description="Validate FILE, then upload it to every selected vehicle at once. "
        "A vehicle keeps its previous mission unless the whole upload arrives. An empty "
        "file (a header-only WPL) or one over --capacity is refused and nothing is sent: "
        "only formation mission clear clears a mission.",
        epilog=EPILOG,
    )
    up.add_argument(
        "file", type=Path, metavar="FILE", help=".toml, QGC WPL 110 or QGroundControl .plan file"
    )
    up.add_argument("--verify", action="store_true", help="download afterwards and compare")
    up.add_argument(
        "--capacity",
        type=integer(1, 65535),
        metavar="N",
        help="the vehicles' mission capacity: a larger mission is refused before anything "
        "is sent (500, this project's FCs)",
    )
    up.set_defaults(func=run_upload)
    down = actions.add_parser(
        "download",
        parents=[connection_parent("1")],
        help="download the missions of the selected vehicles",
        description="Download each selected vehicle's mission as QGC WPL 110: to stdout, or "
        "to --out (with several vehicles, OUT must contain {sysid}); an OUT ending in .plan "
        "is written as a QGroundControl plan.",
        epilog=EPILOG,
    )
    down.add_argument(
        "--out", metavar="FILE", help="file to write, e.g. mission_{sysid}.waypoints or v3.plan"
    )
    down.set_defaults(func=run_download)
    clear = actions.add_parser(
        "clear",
        parents=[connection_parent("all")],
        help="clear the missions of the selected vehicles",
        description="MISSION_CLEAR_ALL to every selected vehicle.",
        epilog=EPILOG,
    )
    clear.set_defaults(func=run_clear)


EXAMPLES = Path(__file__).resolve().parent / "examples"
"""The shipped example missions (package data: also in a pip install)."""


def mission_path(path: Path) -> Path:
    """``path``, or the shipped example of that name when ``path`` does not exist and is
    written as the README writes it (``examples/NAME`` or a bare ``NAME``): so that
    ``formation mission upload examples/lab_mission.toml`` works from any directory."""
    shipped = EXAMPLES / path.name
    if path.exists() or path.parent not in (Path("."), Path("examples")) or not shipped.is_file():
        return path
    print(f"{path}: not here; using the shipped example {shipped}", file=sys.stderr)
    return shipped


def _bad(message: str) -> int:
    print(f"formation mission: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def run_upload(args: argparse.Namespace) -> int:
    from gcs.operator import FormationMission, MissionFileError, load_mission_file
    from gcs.operator.mission_client import same_mission
    from gcs.operator.mission_limits import MISSION_CAPACITY, mission_problem

    capacity = args.capacity or MISSION_CAPACITY
    try:
        sysids = selected(args)
        path = mission_path(args.file)
        mission = load_mission_file(path, capacity)
        for k in sysids:
            items = mission.to_items(k) if isinstance(mission, FormationMission) else mission
            problem = mission_problem(items, capacity)
            if problem is not None:
                raise ValueError(f"{path}: vehicle {k}: {problem}; nothing is sent")
    except (MissionFileError, ValueError) as exc:
        return _bad(str(exc))
    progress = FleetProgress(sysids, "mission upload", args.quiet)

    async def body(op) -> int:
        results = await op.upload_mission(mission, sysids, progress)
        progress.finish()
        if args.verify:
            from gcs.operator.results import TransferResult

            for k, r in list(results.items()):
                if not r.ok:
                    continue
                want = mission.to_items(k) if isinstance(mission, FormationMission) else mission
                try:
                    got = await op.download_mission(k)
                except Exception as exc:  # noqa: BLE001 - reported per vehicle
                    results[k] = TransferResult(False, f"verify: {exc}", r.items)
                    continue
                ok = same_mission(got, [item.with_seq(i) for i, item in enumerate(want)])
                results[k] = TransferResult(
                    ok,
                    r.detail + ("; verified" if ok else "; verify: stored mission differs"),
                    r.items,
                )
        return report(results, f"mission upload of {args.file}")

    return run_async(with_operator(args, body))


def run_download(args: argparse.Namespace) -> int:
    from gcs.operator.plan import PLAN_SUFFIX, format_plan
    from gcs.operator.wpl import format_wpl

    try:
        sysids = selected(args)
    except ValueError as exc:
        return _bad(str(exc))
    if args.out is not None and len(sysids) > 1 and "{sysid}" not in args.out:
        return _bad("--out must contain {sysid} when several vehicles are selected")

    async def body(op) -> int:
        from gcs.operator import MissionTransferError

        code = EXIT_OK
        for k in sysids:
            try:
                items = await op.download_mission(k)
            except MissionTransferError as exc:
                print(f"vehicle {k}: FAILED: {exc}", file=sys.stderr)
                code = EXIT_FAILED
                continue
            if args.out is None:
                if len(sysids) > 1:
                    print(f"# vehicle {k}")
                print(format_wpl(items), end="")
            else:
                path = Path(args.out.replace("{sysid}", str(k)))
                try:
                    plan = path.suffix.lower() == PLAN_SUFFIX
                    text = format_plan(items) if plan else format_wpl(items)
                except ValueError as exc:  # a stored value a .plan cannot hold
                    print(f"vehicle {k}: FAILED: {path}: {exc}", file=sys.stderr)
                    code = EXIT_FAILED
                    continue
                path.write_text(text)
                print(f"vehicle {k}: ok: {len(items)} items -> {path}", file=sys.stderr)
        return code

    return run_async(with_operator(args, body))


def run_clear(args: argparse.Namespace) -> int:
    try:
        sysids = selected(args)
    except ValueError as exc:
        return _bad(str(exc))

    async def body(op) -> int:
        return report(await op.clear_mission(sysids), "mission clear")

    return run_async(with_operator(args, body))
