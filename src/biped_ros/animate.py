"""``biped-animate``: a stick-figure GIF (or MP4) of a recorded run or of an offline simulation.

Command line (console script ``biped-animate``, or ``python -m biped_ros.animate``)::

    biped-animate BAG --out walk.gif [--fps 25] [--speed 1.0] [--start S] [--duration S] [--title T] [--dpi 80]
    biped-animate --npz result.npz --out walk.gif ...

``BAG``: the ground truth ``/biped/state`` of a bag (stance feet reconstructed from the states,
:func:`biped_core.visual.stance_foot_positions`). ``--npz``: a file written by
:func:`biped_core.visual.save_trajectory` (from a ``SimulationResult``: exact stance feet). ``--out``
ending in ``.mp4`` needs ffmpeg; ``.gif`` always works (Pillow). The drawing is
:func:`biped_core.animation.animate`. Exit status 0, or 2 with a message naming the file and the problem.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from biped_core.cli_text import plain


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="biped-animate", description=plain(__doc__.split("\n\n")[0]))
    p.add_argument("bag", nargs="?", help="bag directory (its /biped/state is animated)")
    p.add_argument("--npz", metavar="FILE", help="animate a trajectory file of biped_core.visual.save_trajectory instead")
    p.add_argument("--out", required=True, metavar="FILE", help="output .gif (or .mp4 with ffmpeg)")
    p.add_argument("--fps", type=float, default=25.0, help="frames per second (25)")
    p.add_argument("--speed", type=float, default=1.0, help="sim seconds per animation second (1; 0.25 = slow motion)")
    p.add_argument("--start", type=float, help="first sim time shown, s (default: the start)")
    p.add_argument("--duration", type=float, help="sim seconds shown (default: to the end)")
    p.add_argument("--title", help="figure title (default: the input's name)")
    p.add_argument("--dpi", type=int, default=80, help="pixels per inch of the 8 x 4.2 in figure (80: 640 x 336 pixels)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``biped-animate``; see the module docstring."""
    from biped_core.animation import animate
    from biped_core.model import build_model
    from biped_core.visual import load_trajectory

    parser = build_parser()
    args = parser.parse_args(list(argv) if argv is not None else None)
    if (args.bag is None) == (args.npz is None):
        parser.error("give exactly one input: a BAG directory or --npz FILE")
    try:
        model = build_model()
        if args.npz is not None:
            traj = load_trajectory(args.npz)
        else:
            from biped_bag.run_reader import read_run

            traj = read_run(args.bag, parameters=False).trajectory(model)
        info = animate(
            traj, args.out, fps=args.fps, speed=args.speed, start=args.start, duration=args.duration,
            model=model, title=args.title if args.title is not None else str(args.bag or args.npz), dpi=args.dpi,
        )  # fmt: skip
    except (OSError, ValueError, LookupError) as exc:
        print(f"biped-animate: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(
        f"wrote {info.path}: {info.n_frames} frames at {info.fps:g} fps ({info.writer}), "
        f"sim time {info.t_start:.3f} to {info.t_end:.3f} s at speed {info.speed:g}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
