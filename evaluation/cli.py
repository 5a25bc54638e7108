"""The ``teleop-intent`` command line (also ``python -m evaluation``).

Every user error (a bad file, field or option) ends with exit code 2 and one line on stderr
that names it; ``--debug`` shows the traceback instead. Subcommands import their modules only
when run, so ``teleop-intent --help`` is fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from evaluation.dataset import DatasetError

__all__ = ["CLIError", "build_parser", "main"]

PROG = "teleop-intent"


class CLIError(Exception):
    """A user error found by the command line itself (bad option value, refused output)."""


# -- info --------------------------------------------------------------------------------------
def _cmd_info(args: argparse.Namespace) -> int:
    import numpy as np

    from evaluation.dataset import load_dataset

    ds = load_dataset(args.dataset)
    rows = []
    for s in ds.sessions:
        vis = s.psi_vis
        rows.append(
            {
                "session": s.name,
                "object": s.object,
                "frames": len(s),
                "seconds": round(s.duration, 3),
                "arrays": ",".join(k for k in ("q_dhg", "q_arh", "psi_vis") if s.has(k)) or "-",
                "psi_nan": round(float(np.mean(np.isnan(s.psi))), 4),
                "vis_nan": None if vis is None else round(float(np.mean(np.isnan(vis))), 4),
            }
        )
    if args.json:
        print(json.dumps({"name": ds.name, "fps": ds.fps, "sessions": rows}, indent=2))
        return 0
    print(f"dataset {ds.name!r}: {len(ds)} sessions at {ds.fps:g} fps, objects {', '.join(ds.objects)}")
    head = ["session", "object", "frames", "seconds", "arrays", "psi_nan", "vis_nan"]
    table = [head] + [[("-" if r[h] is None else str(r[h])) for h in head] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(head))]
    for row in table:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)))
    return 0


# -- kinematics --------------------------------------------------------------------------------
def _cmd_fk(args: argparse.Namespace) -> int:
    import numpy as np

    from kinematics import FINGERS, AllegroHand, grasp_angle

    hand = AllegroHand(args.side)
    if args.q is None:
        q = np.zeros(16)
    else:
        try:
            q = np.array([float(v) for v in args.q.split(",")])
        except ValueError:
            raise CLIError(f"--q: {args.q!r} is not 16 comma-separated numbers") from None
        if q.shape != (16,):
            raise CLIError(f"--q: needs 16 joint angles (joint_0.0 … joint_15.0), got {q.size}")
    clipped = hand.clip(q)
    if not np.array_equal(clipped, q):
        print("note: joint angles clipped to the Allegro limits", file=sys.stderr)
    tips = hand.fingertips(clipped)
    print(f"{hand!r}")
    for name, p in zip(FINGERS, tips):
        print(f"  {name:<7} tip  x={p[0]: .4f}  y={p[1]: .4f}  z={p[2]: .4f}  m")
    print(f"  grasp angle theta = {np.degrees(grasp_angle(tips)):.2f} deg")
    return 0


# -- parser ------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Predict the object angle psi ahead in glove-driven teleoperation of an"
        " Allegro hand; compare the paper's networks with Kalman/IMM filters.",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    info = sub.add_parser("info", help="validate a dataset folder or session file and summarise it")
    info.add_argument("dataset", type=Path, help="dataset folder (with dataset.json) or a .npz/.csv session")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(func=_cmd_info)

    fk = sub.add_parser("fk", help="fingertip positions of the Allegro hand for one joint vector")
    fk.add_argument(
        "--q", help="16 comma-separated joint angles in rad (joint_0.0 … joint_15.0); default zeros"
    )
    fk.add_argument("--side", choices=["right", "left"], default="right")
    fk.set_defaults(func=_cmd_fk)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 2 user error, 130 interrupted)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except (CLIError, DatasetError, FileExistsError, FileNotFoundError, ValueError) as exc:
        if args.debug:
            raise
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
