"""``kabuki-jax animate FIT_DIR --out DIR [--faps FILE | --weights FILE] [--fps N]``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

HELP = "animate a fitted face (MPEG-4 FAPs, ARKit weights, or the embedded mie)"
DESCRIPTION = """\
Animate a face that `kabuki-jax fit` wrote to FIT_DIR and write DIR/animated.glb (morph
targets named after the blend shapes and FAP feature points, with the animation track and
the texture), DIR/animation.gif and, when imageio-ffmpeg is installed, DIR/animation.mp4.
Without --faps or --weights it plays the embedded Kabuki mie (3 s at 25 fps)."""
EPILOG = """\
sequence files:
  --faps F.fap    MPEG-4 ASCII FAP file: header '<version> <name> <fps> <frames>', then per
                  frame a mask line of 68 zeros/ones and a value line '<frame> <values...>'
  --faps F.json   {"fps": 25, "frames": [{"3": 300, "31": 80}, ...]} (FAP number or name ->
                  value in FAPU of the fitted face)
  --weights F.csv ARKit-style capture: a header of blend-shape names (eyeBlinkLeft, ...,
                  optional Timecode, HeadYaw/HeadPitch/HeadRoll in radians), one row a frame
"""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``animate`` subcommand to the ``kabuki-jax`` parser's subparsers."""
    p = subparsers.add_parser(
        "animate",
        help=HELP,
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("fit_dir", type=Path, metavar="FIT_DIR", help="a directory written by fit")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--faps", type=Path, metavar="FILE", help="FAP sequence (.fap or .json)")
    src.add_argument("--weights", type=Path, metavar="FILE", help="blend-shape weights (.csv)")
    p.add_argument("--fps", type=float, default=None, help="frame rate (default: the file's)")
    p.add_argument("--size", type=int, default=320, help="GIF/MP4 frame size, pixels")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    return p


def run(args: argparse.Namespace, say) -> None:
    """Run ``kabuki-jax animate``; every input problem raises ``KabukiInputError`` first."""
    from ..io import KabukiInputError, prepare_output_dir
    from ._files import animation_files, load_fit_dir, write_animation
    from ._mie import mie_sequence
    from ._sequence import read_sequence

    if not 16 <= args.size <= 4096:
        raise KabukiInputError(f"--size should lie in [16, 4096] pixels, got {args.size}")
    if args.out.is_dir():  # fail on existing outputs before any work
        prepare_output_dir(args.out, animation_files(), overwrite=args.overwrite)
    t0 = time.perf_counter()
    say(f"reading the fitted face in {args.fit_dir}")
    rig = load_fit_dir(args.fit_dir)
    if args.faps is not None:
        if args.faps.suffix.lower() not in (".fap", ".json"):
            raise KabukiInputError(f"{args.faps}: --faps takes a .fap or .json file")
        seq = read_sequence(args.faps, fps=args.fps)
    elif args.weights is not None:
        if args.weights.suffix.lower() != ".csv":
            raise KabukiInputError(f"{args.weights}: --weights takes a .csv file")
        seq = read_sequence(args.weights, known=rig.blend_names, fps=args.fps)
    else:
        seq = mie_sequence(fps=25.0 if args.fps is None else args.fps)
    paths = write_animation(
        rig, args.out, seq, size=args.size, overwrite=args.overwrite, progress=say
    )
    print(f"wrote {args.out}/ ({', '.join(paths)})")
    print(
        f"  {seq.n_frames} frames at {seq.fps:g} fps ({seq.n_frames / seq.fps:.2f} s), "
        f"{len(rig.target_names)} morph targets ({rig.n_blend} blend shapes)"
    )
    print(f"  time: {time.perf_counter() - t0:.1f} s")
