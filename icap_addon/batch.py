"""Headless batch baking: ``python -m icap_addon TAKE [TAKE ...] --out DIR`` (bpy as a module).

Per take: open ``--blend`` (or start from an empty scene with the default hand), import the capture
(with ``--protocol NAME``, the subject's hand fitted to its markers by that marker protocol first),
estimate, optionally resimulate against ``--against`` objects (names in the .blend) or mesh files
(OBJ/PLY/STL through trimesh, scaled by ``--scale`` and centred at ``--at``), then save
``DIR/<take>.blend`` and ``DIR/<take>.icap.npz`` (the solver's InteractionTrajectory, events, torques
and issues included, by ``InteractionTrajectory.save``: the demo's persistence).  Each take's line
lists the issues of its capture, estimate and resimulation.  Progress per take on stdout, a summary at the end;
the exit code is non-zero when any take failed, and the other takes are still processed.  ``--jobs N``
runs takes in N worker processes (one Blender each: bpy holds one per process).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import traceback
from pathlib import Path


def _parser():
    from icap_addon._solver import solver

    ap = argparse.ArgumentParser(prog="python -m icap_addon", description=__doc__.split("\n")[0])
    ap.add_argument("takes", nargs="+", help="capture files (C3D, TSV, TRC, BVH, CSV; a <name>.json setup beside each)")
    ap.add_argument(
        "--protocol",
        choices=list(solver.PROTOCOLS),
        help="marker protocol: fit the subject's hand to the markers (the default hand re-made to it)",
    )
    ap.add_argument(
        "--marker-height",
        type=_marker_mm,
        default=solver.protocols.MARKER_HEIGHT * 1e3,
        help="with --protocol: the finger markers' centres above the skin (mm; clusters on posts: 10-20)",
    )
    ap.add_argument("--out", required=True, type=Path, help="output folder")
    ap.add_argument("--blend", type=Path, help="a .blend with an iCap hand to start from (default: a new scene)")
    ap.add_argument(
        "--against", nargs="*", default=[], help="object names in the .blend or mesh files to resimulate against"
    )
    ap.add_argument("--scale", type=_positive, default=None, help="size (m) of the largest side of mesh files (> 0)")
    ap.add_argument(
        "--at",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "Z"),
        help="where the top centre of a mesh file goes (m)",
    )
    ap.add_argument("--up", choices=("y", "z"), help="up axis of mesh files (default: y for OBJ, z otherwise)")
    ap.add_argument("--friction", type=_non_negative, default=0.6, help="Coulomb friction coefficient (>= 0)")
    ap.add_argument("--jobs", type=_count, default=1, help="takes processed in parallel (one process each, >= 1)")
    ap.add_argument("--summary-json", type=Path, help=argparse.SUPPRESS)  # a worker's result, for --jobs
    return ap


def _number(kind, ok, cast=float):
    def parse(text):
        try:
            v = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"{text!r}: must be {kind}")
        return v

    return parse


_positive = _number("> 0", lambda v: v > 0)
_non_negative = _number(">= 0", lambda v: v >= 0)
_count = _number("a whole number >= 1", lambda v: v >= 1, int)
_marker_mm = _number("0 to 49 (mm)", lambda v: 0 <= v < 50)


def _check_batch(ap, args):
    """Refuse (argparse's exit 2) before any take is run: two takes that would write the same outputs
    (the same file name in two folders), an output folder that cannot be made or written."""
    stems = {}
    for t in args.takes:
        stems.setdefault(Path(t).stem, []).append(t)
    twice = {s: ts for s, ts in stems.items() if len(ts) > 1}
    if twice:
        ap.error(
            "takes with the same name would overwrite each other's outputs: "
            + "; ".join(f"{s!r} ({', '.join(ts)})" for s, ts in twice.items())
        )
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=args.out):
            pass
    except OSError as e:
        ap.error(f"--out {args.out}: cannot write there ({e.strerror or e})")


def _hand(bpy, args):
    """The iCap hand to work on: the first one in ``--blend``, or the default hand in an empty scene."""
    from icap_addon import rig
    from icap_addon._solver import solver

    if args.blend:
        bpy.ops.wm.open_mainfile(filepath=str(args.blend))
        hands = [o for o in bpy.data.objects if o.type == "ARMATURE" and rig.HAND_PROP in o]
        if not hands:
            raise solver.IcapError(f"{args.blend}: no iCap hand armature in this file")
        return hands[0]
    bpy.ops.wm.read_homefile(use_empty=True, app_template="")
    bpy.ops.icap.add_hand()
    return bpy.context.active_object


def _targets(bpy, args):
    """The objects to resimulate against: named objects of the scene, or mesh files made into objects."""
    from icap_addon import workflow
    from icap_addon._solver import solver

    targets = []
    for a in args.against:
        if a in bpy.data.objects:
            targets.append(bpy.data.objects[a])
        elif Path(a).is_file():
            targets.append(workflow.mesh_object(a, args.scale, args.at, args.up))
        else:
            raise solver.IcapError(f"--against {a!r}: neither an object in the scene nor a mesh file")
    return targets


def _run(bpy, take, args):
    """Import, estimate, resimulate (with ``--against``) and save one take; returns its summary."""
    from icap_addon import workflow
    from icap_addon._solver import solver

    name = Path(take).stem
    if not Path(take).is_file():
        raise solver.IcapError(f"{take}: no such capture file")
    hand = _hand(bpy, args)
    bpy.context.view_layer.objects.active = hand
    capture = workflow.import_capture(
        bpy.context, hand, str(Path(take).resolve()), protocol=args.protocol, marker_height=args.marker_height * 1e-3
    )
    traj = workflow.estimate(bpy.context, hand)
    flagged = sum(int(e.flagged.sum()) for e in traj.events)
    issues = list(capture.issues) + list(traj.issues)
    failed = None
    if args.against:
        bpy.context.scene.icap.friction = args.friction
        run = workflow.resimulate(bpy.context, hand, _targets(bpy, args))
        failed = list(run.result.failed_frames)
        issues += run.issues
    blend = args.out / f"{name}.blend"
    _save_pair(bpy, blend, traj, args.out / f"{name}.icap.npz")
    msg = (
        f"{name}: {len(traj.events)} contact events, {flagged} joint estimates flagged"
        + ("" if failed is None else f", {len(failed)} failed frames")
        + f" -> {blend}"
        + "".join(f"\n  issue: {i}" for i in issues)
    )
    return dict(
        ok=True,
        take=take,
        message=msg,
        events=len(traj.events),
        flagged=flagged,
        failed_frames=[] if failed is None else failed,
        issues=issues,
    )


def _save_pair(bpy, blend, traj, npz):
    """The take's .blend and .npz (the solver's own trajectory, as the demo saves it), both or neither:
    the .blend saved as a copy under a temporary name beside its place and renamed into place once the
    .npz is whole (a full disk or an unwritable path leaves no half of a take, and no ``.blend1``
    backup)."""
    part = blend.with_name(f".{blend.stem}.part.blend")
    try:
        bpy.ops.wm.save_as_mainfile(filepath=str(part.resolve()), copy=True)
        traj.save(npz)  # itself written whole or not at all
        try:
            os.replace(part, blend)
        except OSError:
            npz.unlink(missing_ok=True)
            raise
    finally:
        part.unlink(missing_ok=True)


def process_take(take, args):
    """Run one take; returns a summary dict (ok, message, events, flagged, failed_frames, issues)."""
    for var in ("BLENDER_USER_EXTENSIONS", "BLENDER_USER_SCRIPTS", "BLENDER_USER_CONFIG"):
        os.environ.setdefault(var, tempfile.mkdtemp(prefix="icap-batch-"))
    import bpy

    import icap_addon
    from icap_addon._solver import solver

    try:
        if not hasattr(bpy.ops.icap, "add_hand") or "ICAP_OT_add_hand" not in dir(bpy.types):
            icap_addon.register()
        return _run(bpy, take, args)
    except Exception as e:  # one take's failure must not stop the others
        detail = str(e) if isinstance(e, (solver.IcapError, RuntimeError)) else traceback.format_exc(limit=3)
        return dict(
            ok=False,
            take=take,
            message=f"{Path(take).stem}: FAILED: {detail.strip()}",
            events=0,
            flagged=0,
            failed_frames=[],
            issues=[],
        )


def _worker_argv(take, args, summary):
    """The command line of a worker process for one take (the same options, one take)."""
    argv = [
        sys.executable,
        "-m",
        "icap_addon",
        str(take),
        "--out",
        str(args.out),
        "--friction",
        str(args.friction),
        "--summary-json",
        str(summary),
    ]
    if args.blend:
        argv += ["--blend", str(args.blend)]
    if args.against:
        argv += ["--against", *map(str, args.against)]
    if args.scale:
        argv += ["--scale", str(args.scale)]
    if args.at is not None:
        argv += ["--at", *map(str, args.at)]
    if args.up:
        argv += ["--up", args.up]
    if args.protocol:
        argv += ["--protocol", args.protocol, "--marker-height", str(args.marker_height)]
    return argv


def _in_process(take, args):
    """One take in its own Python process (bpy holds one Blender per process)."""
    import json
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "summary.json"
        run = subprocess.run(_worker_argv(take, args, summary), capture_output=True, text=True)
        if summary.exists():
            return json.loads(summary.read_text())
        tail = (run.stdout + run.stderr).strip().splitlines()[-3:]
        return dict(
            ok=False,
            take=take,
            message=f"{Path(take).stem}: FAILED: worker exited {run.returncode}: " + " | ".join(tail),
            events=0,
            flagged=0,
            failed_frames=[],
            issues=[],
        )


def main(argv=None):
    ap = _parser()
    args = ap.parse_args(argv)
    _check_batch(ap, args)
    results = []
    if args.jobs > 1 and len(args.takes) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            for r in pool.map(lambda t: _in_process(t, args), args.takes):
                print(r["message"], flush=True)
                results.append(r)
    else:
        for k, t in enumerate(args.takes):
            if not args.summary_json:
                print(f"[{k + 1}/{len(args.takes)}] {t}", flush=True)
            r = process_take(t, args)
            print(r["message"], flush=True)
            results.append(r)
    if args.summary_json:
        import json

        args.summary_json.write_text(json.dumps(results[0]))
        return 0 if results[0]["ok"] else 1
    ok = sum(r["ok"] for r in results)
    print(
        f"summary: {ok} of {len(results)} takes done; {sum(r['events'] for r in results)} contact events, "
        f"{sum(r['flagged'] for r in results)} flagged joint estimates, "
        f"{sum(len(r['failed_frames']) for r in results)} failed frames",
        flush=True,
    )
    return 0 if ok == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
