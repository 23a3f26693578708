"""The ``kabuki-jax`` command: fit a drawing, or run the embedded demo."""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

from .face import DEFAULT_HEAD
from .io import MAX_IMAGE_PIXELS

POINTS_HELP = """\
points file format (JSON; pixel coordinates, origin top-left, x right, y down):

  {"points": {"3.12": [412.0, 380.5], "3.7": [520.0, 377.0], "9.3": [468.0, 452.0],
              "8.4": [430.0, 520.0], "8.3": [505.0, 518.0], "2.1": [466.0, 610.0]},
   "extra":  [{"name": "mole", "vertex": 1234, "xy": [480.0, 500.0]}],
   "view":   "auto"}

  - keys of "points" are MPEG-4 facial feature points (FDPs): 2.1 chin, 3.12/3.7 right/left
    outer eye corners, 9.3 nose tip, 8.4/8.3 right/left mouth corners, ... Left and right are
    the subject's own (the subject's left is on the viewer's right in a frontal drawing);
  - "extra" (optional) pins any head vertex by index to a pixel;
  - "outline" (optional): the drawn face contour, [[x, y], ...] in order (no names);
  - "view" (optional): "auto", "front", "left" or "right" (the side of the subject shown);
  - iBUG-68 .pts files are read too (19 of their landmarks map to FDPs);
  - at least 4 points, not all on one line; a profile showing one eye is fine.
"""


# The bounds of TextureSettings (kabuki_jax.pipeline), stated here too so that `--help` and the
# argument checks need no JAX import.
MIN_TEXTURE_SIZE = 16
MAX_TEXTURE_SIZE = 8192

_LONG_QUOTE = re.compile(r"'([^']{80,})'")
_MAX_ARGPARSE_MESSAGE = 300


class _Parser(argparse.ArgumentParser):
    """argparse with the one-line error format of every other user error of the command."""

    def error(self, message: str) -> None:  # type: ignore[override]
        # argparse's own format prints the whole usage block first; one line, with a pointer to
        # the help, is what a user (and a script reading stderr) can act on. argparse quotes
        # the offending argument whole (and lists unrecognised ones unquoted); long ones are
        # cut as every other message cuts a user's input.
        message = _LONG_QUOTE.sub(lambda m: f"'{m.group(1)[:79]}…'", message)
        if len(message) > _MAX_ARGPARSE_MESSAGE:
            message = message[: _MAX_ARGPARSE_MESSAGE - 1] + "…"
        self.exit(2, f"kabuki-jax: error: {_one_line(message)} (see '{self.prog} --help')\n")


class _Progress:
    """Stage messages on stderr with elapsed time, for stages that take more than a second."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.t0 = time.perf_counter()

    def __call__(self, message: str) -> None:
        if not self.quiet:
            print(f"[{time.perf_counter() - self.t0:6.1f}s] {message}", file=sys.stderr, flush=True)


def _add_fit_options(
    p: argparse.ArgumentParser, head: str | None = None, prior: bool = True
) -> None:
    """The fitting options; ``head``: the default ``--head`` (``None``: ``DEFAULT_HEAD``)."""
    g = p.add_argument_group("fitting")
    g.add_argument("--camera", choices=("ortho", "perspective"), default="ortho")
    g.add_argument("--focal", type=float, default=None, help="focal length, pixels (perspective)")
    g.add_argument("--method", choices=("lm", "cg"), default="lm", help="pose solver")
    g.add_argument(
        "--loss", choices=("l2", "huber", "cauchy"), default="huber", help="registration loss"
    )
    g.add_argument(
        "--fix",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="hold a pose parameter during registration (repeatable): yaw_deg, pitch_deg, "
        "roll_deg (degrees), tx, ty (pixels), scale (pixels per metre)",
    )
    g.add_argument("--rigid", action="store_true", help="registration only, no deformation")
    g.add_argument("--max-levels", type=int, default=16, help="RBF levels (1: single level)")
    g.add_argument(
        "--kernel",
        default=None,
        help="RBF kernel name (default: DeformationSettings' default, wendland_c2)",
    )
    g.add_argument("--shrink", type=float, default=0.6, help="radius shrink per level, (0, 1)")
    g.add_argument("--no-symmetry", action="store_true", help="do not mirror hidden points")
    g.add_argument(
        "--no-slide",
        action="store_true",
        help="move the hairline points 11.1-11.3 as head vertices (the paper's way) instead of "
        "re-attaching them under their pixels, which keeps the skull's shape",
    )
    g.add_argument(
        "--outline-deform",
        action="store_true",
        help="the drawn outline constrains the deformation (experimental; it always shapes "
        "the identity prior and the texture)",
    )
    g.add_argument(
        "--outline-levels",
        metavar="N|exact",
        default=None,
        help="with --outline-deform: the outline takes part in the N widest RBF levels "
        "(default 2: it shapes the head smoothly and is approached), or 'exact': in every "
        "level, met like a feature point",
    )
    g.add_argument(
        "--head",
        choices=("makehuman", "ict"),
        default=head,
        help=f"the generic head (default {head or DEFAULT_HEAD})",
    )
    g.add_argument(
        "--prior",
        action=argparse.BooleanOptionalAction,
        default=prior,
        help="fit the head's identity prior with the pose before the RBF (default: "
        + ("on; --no-prior: the registration and RBF alone)" if prior else "off)"),
    )
    g.add_argument(
        "--landmark-std",
        type=float,
        default=None,
        metavar="METRES",
        help="the prior's spread between the drawing's and the head's landmark "
        "definitions, a floor under the chosen point noise (default 0.0042, the two heads' "
        "measured RMS disagreement, scaled per landmark by their disagreement at each point; "
        "0: the points' noise alone)",
    )
    g.add_argument(
        "--one-spread",
        action="store_true",
        help="give every landmark the prior's common spread instead of each its own "
        "(IdentitySettings(per_landmark=False))",
    )
    g.add_argument(
        "--texture-size",
        type=int,
        default=1024,
        help=f"texture side, texels, in [{MIN_TEXTURE_SIZE}, {MAX_TEXTURE_SIZE}] (0: none)",
    )
    g.add_argument("--no-texture", action="store_true", help="geometry only, no texture")
    g.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    g.add_argument("--quiet", action="store_true", help="no progress messages")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="kabuki-jax",
        description="3D faces from ukiyo-e Kabuki drawings with a multilevel RBF network.",
        epilog=POINTS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    fit = sub.add_parser(
        "fit",
        help="fit the head to a drawing and its feature points",
        description="Register, deform and texture the generic MPEG-4 head from a drawing.",
        epilog=POINTS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    fit.add_argument("image", type=Path, help="the drawing (PNG, JPEG, TIFF, ...)")
    fit.add_argument("--points", type=Path, required=True, help="feature points (.json/.pts)")
    fit.add_argument("--out", type=Path, required=True, help="output directory")
    fit.add_argument(
        "--view",
        nargs=2,
        action="append",
        type=Path,
        default=[],
        metavar=("IMAGE", "POINTS"),
        help="another drawing of the same face and its points (repeatable): all views are "
        "fitted as one head, a pose per view (issue 9 §5)",
    )
    fit.add_argument("--kumadori", type=Path, help="a Kumadori make-up image")
    fit.add_argument("--kumadori-points", type=Path, help="the make-up image's feature points")
    fit.add_argument(
        "--kumadori-projection",
        choices=("frontal", "cylindrical"),
        default="frontal",
        help="face parameterisation for the make-up (cylindrical: oshiguma prints)",
    )
    fit.add_argument(
        "--max-pixels",
        type=int,
        default=MAX_IMAGE_PIXELS,
        metavar="N",
        help=f"refuse images of more than N pixels, read from the header before decoding "
        f"(default {MAX_IMAGE_PIXELS:,} = 8192²)",
    )
    _add_fit_options(fit)
    demo = sub.add_parser(
        "demo",
        help="run the whole pipeline on drawings the program makes itself",
        description=(
            "Draws a Kabuki-style face (front and profile) and a Kumadori pattern with known "
            "feature points, fits each view, then both views as one head (multiview/), and "
            "writes the outputs."
        ),
    )
    demo.add_argument("--out", type=Path, required=True, help="output directory")
    # The demo's actor is made of the MakeHuman head's shape targets: fitted with that head,
    # its errors are the method's, not the two heads' disagreement; and without the identity
    # prior: the RBF alone meets the head's own morphs, and with the prior the 3D error is
    # about the same while the front pose tilts 0.9° (measured; benchmarks/RESULTS_fidelity.md).
    # --prior shows it.
    _add_fit_options(demo, head="makehuman", prior=False)
    from .animate import _cli as animate_cli

    animate_cli.add_parser(sub)
    from .edit._cli import add_parser as add_edit_parser

    add_edit_parser(sub)
    _add_batch_parsers(sub)
    return parser


BATCH_EPILOG = """\
DIR holds NAME.json (or NAME.pts) points files, each with an optional image NAME.png, .jpg,
.jpeg, .tif or .tiff beside it. OUT/NAME/ gets the files 'fit' writes (only face.glb,
face.obj and fit.json without an image or with --no-texture); OUT/summary.json lists every
drawing with its status, pose, reprojection errors and, for failures, the reason. Each
drawing's directory appears complete or not at all; a rerun skips the drawings already done.
Ctrl-C stops after the drawing being written.

exit status: 0 every drawing succeeded; 1 some drawings failed (see the summary); 2 a user
error stopped the run before it began (bad DIR or option); 130 interrupted (rerun to go on).
"""


def _add_batch_parsers(sub) -> None:
    batch = sub.add_parser(
        "fit-batch",
        help="fit every drawing of a directory, many at once",
        description="Fit a collection: registration and deformation run batched on all devices.",
        epilog=BATCH_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    batch.add_argument("dir", type=Path, help="directory of points files (and images)")
    batch.add_argument("--out", type=Path, required=True, help="output directory")
    batch.add_argument(
        "--chunk", type=int, default=64, help="drawings per compiled batch (default 64)"
    )
    batch.add_argument(
        "--shard",
        default="0/1",
        metavar="I/N",
        help="fit only the drawings of shard I of N (a stable split by name; each shard "
        "writes summary-I-of-N.json, joined by merge-summaries)",
    )
    batch.add_argument(
        "--workers",
        type=int,
        default=None,
        help="threads that read, bake and write the drawings beside the fit (default: the "
        "usable cores)",
    )
    _add_fit_options(batch)
    merge = sub.add_parser(
        "merge-summaries",
        help="join the summaries of fit-batch shards into summary.json",
        description="Join OUT/summary-I-of-N.json of every shard into OUT/summary.json.",
        epilog="exit status: 0 every shard present and every drawing succeeded; 1 otherwise; "
        "2 a user error (no summaries, shards of different splits).",
    )
    merge.add_argument("out", type=Path, help="the fit-batch output directory")
    merge.add_argument("files", type=Path, nargs="*", help="summary files (default: all in OUT)")
    merge.add_argument("--quiet", action="store_true", help="no report")


def _fit_kwargs(args: argparse.Namespace) -> dict:
    """The settings Modules the fit flags describe (checked with the flags' names first)."""
    import math

    from .io import KabukiInputError, quoted

    if not 0 < args.shrink < 1:
        raise KabukiInputError(f"--shrink should lie in (0, 1), got {args.shrink}")
    if args.max_levels < 1:
        raise KabukiInputError(f"--max-levels should be ≥ 1, got {args.max_levels}")
    if args.texture_size != 0 and not MIN_TEXTURE_SIZE <= args.texture_size <= MAX_TEXTURE_SIZE:
        raise KabukiInputError(
            f"--texture-size should lie in [{MIN_TEXTURE_SIZE}, {MAX_TEXTURE_SIZE}] texels "
            f"(or be 0: no texture), got {args.texture_size}"
        )
    from .rbf import KERNELS

    if args.kernel is not None and args.kernel.lower() not in KERNELS:
        raise KabukiInputError(
            f"unknown --kernel {quoted(args.kernel)}; choose from {sorted(KERNELS)}"
        )
    if args.camera == "perspective" and args.focal is None:
        raise KabukiInputError("--camera perspective needs --focal (pixels)")
    if args.camera == "ortho" and args.focal is not None:
        raise KabukiInputError("--focal is only used with --camera perspective")
    if args.focal is not None and not 0 < args.focal < float("inf"):
        raise KabukiInputError(f"--focal should be a finite number > 0, got {args.focal}")
    from .camera import Orthographic, Perspective
    from .deform import MAX_LEVELS, DeformationSettings
    from .pipeline import TextureSettings
    from .register import L2, Cauchy, Huber, RegistrationSettings, default_solver

    if args.max_levels > MAX_LEVELS:
        raise KabukiInputError(f"--max-levels should be ≤ {MAX_LEVELS}, got {args.max_levels}")
    registration = RegistrationSettings(
        camera=Orthographic() if args.camera == "ortho" else Perspective(args.focal),
        loss={"l2": L2, "huber": Huber, "cauchy": Cauchy}[args.loss](),
        solver=None if args.method == "lm" else default_solver("cg"),
        fix=_parse_fix(args.fix),
    )
    outline_levels = 2
    if args.outline_levels is not None:
        if not args.outline_deform:
            raise KabukiInputError("--outline-levels is only used with --outline-deform")
        text = args.outline_levels.strip().lower()
        if text == "exact":
            outline_levels = None
        elif text.isascii() and text.isdigit() and int(text) >= 1:  # "²" is a digit to str
            outline_levels = int(text)
        else:
            raise KabukiInputError(
                f"--outline-levels should be an integer ≥ 1 or 'exact', got {args.outline_levels!r}"
            )
    deformation = None
    if not args.rigid:
        deformation = DeformationSettings(
            **({} if args.kernel is None else {"kernel": args.kernel.lower()}),
            shrink=args.shrink,
            max_levels=args.max_levels,
            symmetric=not args.no_symmetry,
            outline=args.outline_deform,
            outline_levels=outline_levels,
            slide=() if args.no_slide else None,
        )
    texture = None
    if args.texture_size and not args.no_texture:
        texture = TextureSettings(size=args.texture_size)
    from .face import load_head
    from .shape import IdentitySettings

    identity = None
    if args.landmark_std is not None:
        if not args.prior:
            raise KabukiInputError("--landmark-std is the prior's: it cannot go with --no-prior")
        if not (math.isfinite(args.landmark_std) and args.landmark_std >= 0):
            raise KabukiInputError(
                f"--landmark-std should be a finite number ≥ 0 (metres), got {args.landmark_std}"
            )
    if args.one_spread and not args.prior:
        raise KabukiInputError("--one-spread is the prior's: it cannot go with --no-prior")
    if args.prior:
        spread = {} if args.landmark_std is None else {"landmark_std": args.landmark_std}
        if args.one_spread:
            spread["per_landmark"] = False
        identity = IdentitySettings(**spread)
    return dict(
        registration=registration,
        deformation=deformation,
        texture=texture,
        head=load_head(args.head),
        identity=identity,
    )


def _parse_fix(items: Sequence[str]) -> dict[str, float] | None:
    import math

    from .io import KabukiInputError, quoted
    from .register import FIXABLE_PARAMETERS

    fix: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in FIXABLE_PARAMETERS:
            names = ", ".join(FIXABLE_PARAMETERS)
            raise KabukiInputError(
                f"--fix {quoted(item)}: expected NAME=VALUE with NAME one of {names}"
            )
        try:
            number = float(value)
        except ValueError:
            raise KabukiInputError(
                f"--fix {quoted(item)}: {quoted(value)} is not a number"
            ) from None
        if not math.isfinite(number) or (name == "scale" and number <= 0):
            raise KabukiInputError(
                f"--fix {quoted(item)}: the value must be finite (and scale > 0)"
            )
        fix[name] = number
    return fix or None


def _check_output(out: Path, names: Sequence[str], overwrite: bool) -> None:
    """Refuse an output directory the run could not write into, before any work is done.

    Nothing is created here: the directory is made only when the outputs are committed
    (:func:`kabuki_jax.io.staged_outputs`), so a run that fails on its inputs leaves no trace.
    """
    from .io import KabukiInputError, prepare_output_dir

    if out.is_dir():
        # On an existing directory this only checks (clashes, names taken by directories).
        prepare_output_dir(out, names, overwrite=overwrite)
        return
    if os.path.lexists(out):
        raise KabukiInputError(f"{out}: output path exists and is not a directory")
    ancestor = out.parent
    while not os.path.lexists(ancestor) and ancestor.parent != ancestor:
        ancestor = ancestor.parent
    if os.path.lexists(ancestor) and not ancestor.is_dir():
        raise KabukiInputError(f"{out}: cannot create the output directory: {ancestor} is a file")


def _report(fit, out: Path, elapsed: float) -> None:
    for text in fit.warnings:
        print(f"kabuki-jax: warning: {text}", file=sys.stderr)
    errs = fit.point_errors_px()
    reg = fit.registration
    yaw, pitch, roll = (float(a) for a in fit.pose.yaw_pitch_roll_deg())
    print(f"wrote {out}/ (face.glb, face.obj, texture.png, fit.json, previews)")
    print(
        f"  pose: yaw {yaw:.1f}°, pitch {pitch:.1f}°, roll {roll:.1f}°, "
        f"scale {float(fit.pose.scale):.1f} px/m"
    )
    print(
        f"  reprojection error, rigid registration: RMS {float(reg.rms):.2f} px "
        f"over {len(fit.names)} points"
    )
    worst = max(errs, key=errs.get)
    print(f"  reprojection error, final face: max {errs[worst]:.2e} px (at {worst})")
    if fit.deformation is not None:
        print(f"  RBF levels: {int(fit.deformation.rbf.n_levels)}")
    else:
        print("  RBF levels: none (--rigid)")
    print(f"  time: {elapsed:.1f} s")


def _run_fit(args: argparse.Namespace, say: _Progress) -> None:
    from .batch import KabukiViewWarning
    from .export import OUTPUT_FILES, export_fit
    from .io import KabukiInputError, check_max_pixels, read_image, read_points
    from .pipeline import KumadoriInput, fit_drawing

    kwargs = _fit_kwargs(args)
    try:
        max_pixels = check_max_pixels(args.max_pixels)
    except ValueError as err:
        raise KabukiInputError(f"--max-pixels: {err}") from None
    if (args.kumadori is None) != (args.kumadori_points is None):
        raise KabukiInputError("--kumadori and --kumadori-points go together")
    # Fail on an existing output before any work is done.
    _check_output(args.out, OUTPUT_FILES, args.overwrite)
    image = read_image(args.image, max_pixels=max_pixels)
    points = read_points(args.points, image_size=(image.shape[1], image.shape[0]))
    kumadori = None
    if args.kumadori is not None:
        kimg = read_image(args.kumadori, max_pixels=max_pixels)
        kpts = read_points(args.kumadori_points, image_size=(kimg.shape[1], kimg.shape[0]))
        kumadori = KumadoriInput(kimg, kpts, parameterisation=args.kumadori_projection)
    t0 = time.perf_counter()
    if args.view:
        images, points_list = [image], [points]
        for image_path, points_path in args.view:
            extra = read_image(image_path, max_pixels=max_pixels)
            images.append(extra)
            points_list.append(
                read_points(points_path, image_size=(extra.shape[1], extra.shape[0]))
            )
        from .multiview import fit_views

        fit = fit_views(images, points_list, kumadori=kumadori, progress=say, **kwargs)
        export_fit(fit, args.out, overwrite=args.overwrite, progress=say)
        _report_views(fit, args.out, time.perf_counter() - t0)
        return
    with warnings.catch_warnings():  # reported by _report, as one line each
        warnings.simplefilter("ignore", KabukiViewWarning)
        fit = fit_drawing(image, points, kumadori=kumadori, progress=say, **kwargs)
    export_fit(fit, args.out, overwrite=args.overwrite, progress=say)
    _report(fit, args.out, time.perf_counter() - t0)


def _report_views(fit, out: Path, elapsed: float) -> None:
    for text in fit.warnings:
        print(f"kabuki-jax: warning: {text}", file=sys.stderr)
    print(
        f"wrote {out}/ (face.glb, face.obj, texture.png, fit.json, previews): one head, "
        f"{len(fit.views)} views"
    )
    for i, view in enumerate(fit.views):
        yaw, pitch, roll = (float(a) for a in view.pose.yaw_pitch_roll_deg())
        worst = float(max(view.errors_px)) if len(view.errors_px) else 0.0
        print(
            f"  view {i} ({view.points.source}): yaw {yaw:.1f}°, pitch {pitch:.1f}°, "
            f"roll {roll:.1f}°; {len(view.names)} points, max error {worst:.2e} px"
        )
    if fit.deformation is not None:
        print(f"  RBF levels: {int(fit.deformation.rbf.n_levels)}")
    print(f"  time: {elapsed:.1f} s")


def _run_demo(args: argparse.Namespace, say: _Progress) -> None:
    from .animate import animation_files, write_animation
    from .export import OUTPUT_FILES, export_fit
    from .io import staged_outputs, write_image, write_points
    from .pipeline import KumadoriInput, fit_drawing

    kwargs = _fit_kwargs(args)
    out = Path(args.out)
    inputs = (
        "input_front.png",
        "input_front.points.json",
        "input_profile.png",
        "input_profile.points.json",
        "input_kumadori.png",
        "input_kumadori.points.json",
    )
    _check_output(out, (*OUTPUT_FILES, *inputs, *animation_files()), args.overwrite)
    _check_output(out / "profile", OUTPUT_FILES, args.overwrite)
    _check_output(out / "multiview", OUTPUT_FILES, args.overwrite)
    # Imported after the checks: the drawing code is the heaviest import of the package.
    from .demo import draw_kabuki, draw_kumadori

    say("drawing the demo inputs (front, profile, Kumadori)")
    front = draw_kabuki("front")
    profile = draw_kabuki("profile")
    makeup = draw_kumadori()
    with staged_outputs(out, inputs, overwrite=args.overwrite) as st:
        for name, d in (("front", front), ("profile", profile), ("kumadori", makeup)):
            write_image(st.path(f"input_{name}.png"), d.image)
            write_points(st.path(f"input_{name}.points.json"), d.points)
    t0 = time.perf_counter()
    say("fitting the front drawing with its Kumadori")
    kumadori = KumadoriInput(makeup.image, makeup.points)
    fit = fit_drawing(front.image, front.points, kumadori=kumadori, progress=say, **kwargs)
    export_fit(fit, out, overwrite=args.overwrite, progress=say)
    _report(fit, out, time.perf_counter() - t0)
    say("animating the front fit: the embedded mie")
    write_animation(fit, out, overwrite=args.overwrite, progress=say)
    t0 = time.perf_counter()
    say("fitting the profile drawing")
    fit_p = fit_drawing(profile.image, profile.points, progress=say, **kwargs)
    export_fit(fit_p, out / "profile", overwrite=args.overwrite, progress=say)
    _report(fit_p, out / "profile", time.perf_counter() - t0)
    from .multiview import fit_views

    t0 = time.perf_counter()
    say("fitting the front and profile drawings as one head, with the Kumadori")
    fit_m = fit_views(
        [front.image, profile.image],
        [front.points, profile.points],
        kumadori=kumadori,
        progress=say,
        **kwargs,
    )
    export_fit(fit_m, out / "multiview", overwrite=args.overwrite, progress=say)
    _report_views(fit_m, out / "multiview", time.perf_counter() - t0)
    print("the demo inputs were drawn by kabuki_jax itself (see input_*.png)")


def _one_line(message: str) -> str:
    # A message is one line by contract; a file name may still hold a line break.
    return message.replace("\r", "\\r").replace("\n", "\\n")


def _fail(message: object) -> int:
    print(f"kabuki-jax: error: {_one_line(str(message))}", file=sys.stderr)
    return 2


def _run_fit_batch(args: argparse.Namespace, say: _Progress) -> int:
    from .collection import fit_collection, parse_shard, progress_bar
    from .io import KabukiInputError

    if args.chunk < 1 or args.chunk > 4096:
        raise KabukiInputError(f"--chunk should lie in [1, 4096], got {args.chunk}")
    if args.workers is not None and not 1 <= args.workers <= 256:
        raise KabukiInputError(f"--workers should lie in [1, 256], got {args.workers}")
    shard = parse_shard(args.shard)
    if not args.dir.is_dir():
        raise KabukiInputError(f"{args.dir}: not a directory of points files")
    settings = _fit_kwargs(args)
    status, counts = fit_collection(
        args.dir,
        args.out,
        settings=settings,
        chunk=args.chunk,
        shard=shard,
        texture=settings["texture"] is not None,
        overwrite=args.overwrite,
        progress_bar=progress_bar(args.quiet),
        log=say,
        workers=args.workers,
    )
    counts_text = ", ".join(f"{v} {k}" for k, v in counts.items()) or "no drawings"
    print(
        f"{args.out}: {counts_text}" + (" (interrupted: rerun to go on)" if status == 130 else "")
    )
    return status


def _run_merge(args: argparse.Namespace) -> int:
    from .collection import merge_summaries

    status, merged = merge_summaries(args.out, args.files)
    if not args.quiet:
        counts = ", ".join(f"{v} {k}" for k, v in merged["counts"].items()) or "no drawings"
        missing = merged["missing_shards"]
        print(
            f"{args.out / 'summary.json'}: {merged['shards']} shard(s), {counts}"
            + (f"; missing shards {missing}" if missing else "")
        )
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command with ``argv`` (default ``sys.argv[1:]``) and return its exit code.

    0 on success. 2 for a user error (a `KabukiInputError`: a bad file, argument or output
    directory; argparse's own errors too), for a request the system refuses (an ``OSError``:
    disk full, permission denied) and for running out of memory, each reported as one
    ``kabuki-jax: error: ...`` line on stderr. 130 after Ctrl-C. Anything else is a bug in
    kabuki_jax and is raised with its traceback, not dressed up as a user error.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or an argument error (2), already printed
        return e.code if isinstance(e.code, int) else 2
    say = _Progress(args.quiet)
    from .io import KabukiInputError

    try:
        if args.command == "fit":
            _run_fit(args, say)
        elif args.command == "animate":
            from .animate import _cli as animate_cli

            animate_cli.run(args, say)
        elif args.command == "edit":
            from .edit._cli import run as run_edit

            run_edit(args, say)
        elif args.command == "fit-batch":
            return _run_fit_batch(args, say)
        elif args.command == "merge-summaries":
            return _run_merge(args)
        else:
            _run_demo(args, say)
    except KabukiInputError as e:
        return _fail(e)
    except OSError as e:  # the system refused a read or write (disk full, permissions)
        return _fail(e)
    except MemoryError:
        return _fail("out of memory (a smaller --max-pixels or --texture-size may help)")
    except KeyboardInterrupt:
        print("kabuki-jax: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
