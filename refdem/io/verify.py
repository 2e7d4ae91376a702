"""``refdem verify TRAJ.h5``: check every frame, every checksum and the restart state of a trajectory.

Reads every dataset of the file (HDF5's fletcher32 filter checks each chunk as it is read),
each frame's rows one frame at a time (so that a damaged chunk is traced to the frames it
holds), and the restart groups (their own checksum, and the checksum of the frame they
belong to: :func:`refdem.io.h5md.restart_problem`). It prints what is damaged and what is
usable: the leading frames that read cleanly, and whether ``refdem run --restart`` can
continue the file. Exit status 0: everything is intact; 1: damage found (the report says
what is still usable); 2: not a readable trajectory at all.
"""

from __future__ import annotations

import json

import h5py

from refdem.errors import InputError
from .h5md import CONTACT_COLUMNS, OPEN_MARK, Trajectory, _first_line, restart_problem


def register(subparsers):
    v = subparsers.add_parser("verify", help="check every frame, the checksums and the restart state of a trajectory")
    v.add_argument("file", metavar="TRAJ.h5")
    v.add_argument("--json", action="store_true", help="print JSON (default: a short report)")
    v.set_defaults(func=cmd_verify)


def verify(path) -> dict:
    """The report of :func:`cmd_verify` as a dict (raises InputError if the file is not a trajectory)."""
    with Trajectory(path) as traj:
        f = traj.file
        recorded = int(f.attrs.get("frames", 0))
        damaged = {}  # dataset -> first problem

        def read(name, selection=()):
            try:
                f[name][selection]
                return True
            except (OSError, RuntimeError, ValueError, KeyError) as exc:
                damaged.setdefault(name, _first_line(exc))
                return False

        bad_frames = set()
        frames = traj.n_frames
        offsets = None
        if read("contacts/offset", slice(0, frames + 1)):
            offsets = f["contacts/offset"][: frames + 1]
        for k in range(frames):
            ok = True
            for name in ("position", "velocity", "angular_velocity"):
                for part in ("step", "time", "value"):
                    ok &= read(f"particles/all/{name}/{part}", k)
            for part in ("step", "time"):
                ok &= read(f"contacts/{part}", k)
            if offsets is None:
                ok = False
            else:
                lo, hi = int(offsets[k]), int(offsets[k + 1])
                if not 0 <= lo <= hi:
                    damaged.setdefault("contacts/offset", f"offsets of frame {k} are {lo}, {hi}")
                    ok = False
                else:
                    for name in CONTACT_COLUMNS:
                        ok &= read(f"contacts/{name}", slice(lo, hi))
            if not ok:
                bad_frames.add(k)
        # everything else: static datasets, observables, parameters
        rows = int(f.attrs.get("observable_rows", frames))

        def visit(name, obj):
            if not isinstance(obj, h5py.Dataset) or name.startswith(("particles/all/position", "particles/all/velocity",
                                                                       "particles/all/angular_velocity", "contacts/",
                                                                       "restart")):
                return
            if name.startswith("observables/"):
                read(name, slice(0, rows))
            else:
                read(name)
        try:
            f.visititems(visit)
        except (OSError, RuntimeError, ValueError, KeyError) as exc:
            damaged.setdefault("(groups)", f"the group structure is damaged: {_first_line(exc)}")
        observables_ok = not any(name.startswith("observables/") for name in damaged)
        usable = next((k for k in range(frames) if k in bad_frames), frames)
        restart = {}
        for name in ("restart", "restart_next"):
            if name in f:
                restart[name] = restart_problem(f, name, recorded) or "usable"
        continuable = traj.truncated is None and any(v == "usable" for v in restart.values())
        if traj.truncated is not None:
            restart["file"] = f"the file lost its last {traj.truncated[1] - traj.truncated[0]} bytes: not continuable"
        return {
            "file": str(path), "frames_recorded": recorded, "frames_readable": frames,
            "truncated_bytes": None if traj.truncated is None else traj.truncated[1] - traj.truncated[0],
            "damaged_frames": sorted(bad_frames), "usable_frames": usable,
            "damaged_datasets": {"/" + k: v for k, v in damaged.items()}, "observables_intact": observables_ok,
            "restart": restart, "continuable": continuable,
            "flushed_frame_counted": frames == recorded + 1,
            "left_open": int(f.attrs.get(OPEN_MARK, 0)) == 1,
            "intact": not damaged and not bad_frames and frames >= recorded and continuable,
        }


def cmd_verify(args) -> int:
    try:
        report = verify(args.file)
    except InputError as exc:
        if args.json:
            print(json.dumps({"file": args.file, "readable": False, "error": str(exc)}))
            return 2
        raise
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(summary(report))
    return 0 if report["intact"] else 1


def summary(r: dict) -> str:
    lines = [f"{r['file']}: {r['frames_recorded']} frames recorded, {r['frames_readable']} readable"
             + (f" (the file lost its last {r['truncated_bytes']} bytes)" if r["truncated_bytes"] else "")]
    if r["flushed_frame_counted"]:
        lines.append(f"  frame {r['frames_recorded']} was written but its commit was cut off; its data and restart "
                     "state match, so it counts (appending commits it)")
    if r.get("left_open"):
        lines.append("  its writer did not close it (a killed run): appending first rewrites it from its complete "
                     "frames and restart state")
    for name, problem in r["damaged_datasets"].items():
        lines.append(f"  damaged: {name}: {problem}")
    if r["damaged_frames"]:
        shown = ", ".join(str(k) for k in r["damaged_frames"][:20]) + (" ..." if len(r["damaged_frames"]) > 20 else "")
        lines.append(f"  damaged frames: {shown}")
    for name, state in r["restart"].items():
        lines.append(f"  restart /{name}: {state}" if name != "file" else f"  restart: {state}")
    if not r["restart"]:
        lines.append("  restart: none (the file cannot be continued)")
    usable = r["usable_frames"]
    if r["intact"]:
        lines.append(f"  intact: every frame, checksum and the restart state; refdem run --restart {r['file']} "
                     "--steps N continues it")
    else:
        lines.append(f"  usable: frames 0..{usable - 1} ({usable} frames)" if usable else "  usable: no frame")
        if r["continuable"] and not r["damaged_frames"]:
            lines.append(f"  it can be continued: refdem run --restart {r['file']} --steps N")
        elif r["continuable"]:
            lines.append("  the restart state is intact, but earlier frames are damaged")
    return "\n".join(lines)


__all__ = ["verify", "cmd_verify", "register"]
