"""``capd motion OP …``: the motion library's operations on files (BVH, ASF/AMC, takes, C3D); no motion numerics here.

Formats come from the suffixes (``capd.formats.convert``). Time markers come from a take's
header, a C3D file's events (as the C3D reader maps them) and, for BVH and AMC files, which have
no place for them, a sidecar ``NAME.markers.toml`` beside the file. Every operation is a
one-node recipe (``capd.motion.recipe``), so ``compose`` runs exactly what the single commands
run. Everything is computed before anything is written; an existing OUT (or its sidecar) is
refused unless ``--force``; bad input is one line naming the file, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from capd.commands.takes import resolve_take
from capd.errors import FormatError, UsageError
from capd.files import write_text_atomically
from capd.formats.asf_amc import DEFAULT_RATE_HZ
from capd.formats.bvh import METRES_PER_UNIT
from capd.formats.c3d_take import ANALOG_DEVICE
from capd.formats.convert import ConvertOptions, file_format, load, save
from capd.motion.clip import Motion, from_take, to_take
from capd.motion.markers import add_markers, format_sidecar, parse_sidecar, remove_markers, sidecar_name
from capd.progress import ProgressBar
from capd.takes.model import TakeData, TimeMarker
from capd.takes.writer import default_takes_folder, write_take

if TYPE_CHECKING:
    from capd.motion.recipe import Recipe

SIDECAR_FORMATS = ("bvh", "amc")


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "motion", help="cut, filter, warp, join, loop and blend motions (BVH, AMC, takes, C3D)"
    )
    ops = parser.add_subparsers(dest="op", metavar="OP", required=True)

    def op(name: str, text: str, inputs: str = "one") -> argparse.ArgumentParser:
        sub: argparse.ArgumentParser = ops.add_parser(name, help=text, description=text)
        if inputs == "one":
            sub.add_argument("inputs", nargs=1, metavar="IN", help="a .bvh, .amc, .take or .c3d file")
        elif inputs == "two":
            sub.add_argument("inputs", nargs=2, metavar="IN", help="the first and second motion")
        else:
            sub.add_argument("inputs", nargs="+", metavar="IN", help="the motions, first operand first")
        sub.add_argument("-o", "--output", required=name != "mark", help="the file to write (.bvh, .take, .c3d, .csv)")
        _file_options(sub)
        return sub

    cut = op("cut", "keep the frames from --from up to (not including) --to")
    cut.add_argument("--from", dest="start", default="0", help="seconds, or frames with an f suffix (120f)")
    cut.add_argument("--to", dest="end", help="seconds or frames (default: the end)")
    cut.set_defaults(func=run_op, build=lambda a: {"from": a.start, "to": a.end})

    resample = op("resample", "the same motion at another frame rate")
    resample.add_argument("--rate", type=float, required=True, help="frames per second")
    resample.set_defaults(func=run_op, build=lambda a: {"rate": a.rate})

    filt = op("filter", "low-pass, or gains per frequency band (Bruderlin & Williams)")
    kind = filt.add_mutually_exclusive_group(required=True)
    kind.add_argument("--lowpass", type=float, metavar="HZ", help="zero-phase Butterworth cut-off")
    kind.add_argument("--bands", type=_numbers, metavar="G0,G1,…", help="gains from the finest band to the coarsest")
    filt.add_argument("--joints", type=_names, metavar="J,…", help="only these joints or channels")
    filt.set_defaults(func=run_op, build=lambda a: {"lowpass": a.lowpass, "bands": a.bands, "joints": a.joints})

    warp = op("warp", "re-time: the pose at SRC appears at DST; optional displacement keys")
    warp.add_argument("--key", action="append", type=_key, default=[], metavar="SRC:DST", help="seconds; repeat")
    warp.add_argument(
        "--displace", action="append", type=_displacement, default=[], metavar="JOINT@T:RX,RY,RZ",
        help="turn JOINT by a rotation vector (degrees, parent's axes) at output time T; repeat",
    )  # fmt: skip
    warp.add_argument(
        "--move", action="append", type=_displacement, default=[], metavar="JOINT@T:X,Y,Z",
        help="move JOINT by metres (parent's frame) at output time T; repeat",
    )  # fmt: skip
    warp.set_defaults(func=run_op, build=_warp_params)

    concat = op("concat", "motions end to end, roots aligned on the ground", inputs="many")
    concat.add_argument("--transition", type=float, default=0.0, metavar="SECONDS", help="blend window (0: direct)")
    concat.set_defaults(func=run_op, build=lambda a: {"transition": a.transition})

    transition = op("transition", "only the blended window between two motions", inputs="two")
    transition.add_argument("--window", type=float, required=True, metavar="SECONDS")
    transition.set_defaults(func=run_op, build=lambda a: {"window": a.window})

    cyclify = op("cyclify", "a seamless loop: the end eased into the start")
    cyclify.add_argument("--window", type=float, metavar="SECONDS", help="default: a quarter, at most 0.5 s")
    cyclify.set_defaults(func=run_op, build=lambda a: {"window": a.window})

    blend = op("blend", "blend motions by weights, by skeleton parts, synchronised by markers", inputs="many")
    blend.add_argument("--weights", type=_numbers, metavar="W,…", help="one per motion (default: equal)")
    blend.add_argument(
        "--part", action="append", type=_part, default=[], metavar="K:JOINT",
        help="the subtree from JOINT takes operand K's motion (1 is the first); repeat",
    )  # fmt: skip
    blend.add_argument("--sync", action="store_true", help="time-warp operands so same-named markers coincide")
    blend.set_defaults(func=run_op, build=_blend_params)

    mark = op("mark", "list, add or remove time markers (in place, or into -o OUT)")
    mark.add_argument("--add", action="append", type=_marker, default=[], metavar="NAME@SECONDS", help="repeat")
    mark.add_argument("--remove", action="append", default=[], metavar="NAME", help="every marker of NAME; repeat")
    mark.add_argument("--list", action="store_true", help="print the markers (after any change)")
    mark.set_defaults(func=run_mark)

    compose = ops.add_parser("compose", help="run a recipe: a tree of operations (docs/recipes.md)")
    compose.add_argument("recipe", help="a RECIPE.toml")
    compose.add_argument("-o", "--output", help="the file to write (default: the recipe's output)")
    _file_options(compose)
    compose.set_defaults(func=run_compose)


def _file_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--force", action="store_true", help="replace OUT (and its markers sidecar) if it exists")
    parser.add_argument("--bvh-units", choices=sorted(METRES_PER_UNIT), default="cm", help="BVH inputs' length unit")
    parser.add_argument("--bvh-up", choices=("y", "z"), default="y", help="BVH inputs' up axis")
    parser.add_argument("--asf", help="the ASF skeleton of AMC inputs (default: found beside each)")
    parser.add_argument("--amc-rate", type=float, default=DEFAULT_RATE_HZ, help="AMC inputs' frame rate")
    parser.add_argument("--takes", metavar="DIR", help="the takes folder, where inputs given by bare name are found")


# ------------------------------------------------------------------------------ words


def _numbers(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected numbers separated by commas") from None


def _names(text: str) -> list[str]:
    names = [v.strip() for v in text.split(",") if v.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected names separated by commas")
    return names


def _key(text: str) -> tuple[float, float]:
    source, _, target = text.partition(":")
    try:
        return float(source), float(target)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected SRC:DST in seconds, e.g. 1.0:1.5") from None


def _displacement(text: str) -> tuple[str, float, tuple[float, float, float]]:
    joint, _, rest = text.partition("@")
    time_text, _, values = rest.partition(":")
    try:
        vector = [float(v) for v in values.split(",")]
        if not joint or len(vector) != 3:
            raise ValueError(text)
        return joint, float(time_text), (vector[0], vector[1], vector[2])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected JOINT@SECONDS:X,Y,Z") from None


def _part(text: str) -> tuple[int, str]:
    number, _, joint = text.partition(":")
    if not number.isdigit() or int(number) < 1 or not joint:
        raise argparse.ArgumentTypeError(f"{text!r}: expected K:JOINT, K counting operands from 1")
    return int(number), joint


def _marker(text: str) -> TimeMarker:
    name, _, time_text = text.rpartition("@")
    try:
        if not name:
            raise ValueError(text)
        return TimeMarker(name, float(time_text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME@SECONDS, e.g. LeftFootStrike@0.42") from None


def _warp_params(args: argparse.Namespace) -> dict[str, Any]:
    displace = [{"joint": j, "time": t, "rotate": list(v)} for j, t, v in args.displace]
    displace += [{"joint": j, "time": t, "move": list(v)} for j, t, v in args.move]
    return {"keys": [list(k) for k in args.key], "displace": displace or None}


def _blend_params(args: argparse.Namespace) -> dict[str, Any]:
    parts = [{"operand": k, "joint": joint} for k, joint in args.part]
    return {"weights": args.weights, "parts": parts or None, "sync": args.sync or None}


# ------------------------------------------------------------------------------ files


class Library:
    """The files an operation reads, each read once, with the take each came from.

    A name is a path (relative to ``folder``, a recipe's, when given); a bare name that is no
    file there is a motion of the takes folder, as ``capd takes``, ``convert`` and the monitor's
    library name them (``walk.bvh``, ``scene12.take``, ``scene12``)."""

    def __init__(self, args: argparse.Namespace, folder: Path | None = None) -> None:
        self.options = ConvertOptions(
            bvh_units=args.bvh_units, bvh_up=args.bvh_up, asf=args.asf, amc_rate_hz=args.amc_rate
        )
        self.folder = folder
        self.takes_folder = Path(args.takes).expanduser() if args.takes else default_takes_folder()
        self.takes: dict[str, TakeData] = {}

    def path(self, name: str) -> str:
        path = self.folder / name if self.folder is not None and not Path(name).is_absolute() else Path(name)
        if path.exists() or Path(name).name != name:
            return str(path)
        try:
            return str(resolve_take(name, self.takes_folder))
        except FormatError:
            return str(path)

    def load(self, name: str) -> Motion:
        path = self.path(name)
        if not Path(path).is_file():
            if Path(name).name == name:
                raise FormatError(
                    path, f"no such file, nor a motion of that name in the takes folder {self.takes_folder}"
                )
            raise FormatError(path, "no such file")
        data = load(path, self.options)
        if file_format(path) in SIDECAR_FORMATS:
            sidecar = Path(sidecar_name(path))
            if sidecar.is_file():
                data.header.markers = read_sidecar(sidecar)
        self.takes[name] = data
        return from_take(data, path)


def read_sidecar(path: Path) -> list[TimeMarker]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise FormatError(str(path), f"cannot read: {error}") from error
    return parse_sidecar(text, str(path))


def check_output(output: str, inputs: list[str], force: bool) -> None:
    """UsageError/FormatError before any work when OUT cannot or must not be written."""
    kind = file_format(output)
    if kind not in ("take", "c3d", "bvh", "csv"):
        raise UsageError(f"{output}: capd motion writes .bvh, .take, .c3d or .csv files")
    target = Path(output).resolve()
    if any(Path(i).exists() and Path(i).resolve() == target for i in inputs):
        raise UsageError(f"{output}: is an input; write the result to a new file")
    if not force:
        for path in (output, sidecar_name(output)) if kind == "bvh" else (output,):
            if Path(path).exists():
                raise FormatError(path, "exists already (use --force to overwrite)")


def write_result(motion: Motion, template: TakeData, output: str, force: bool) -> None:
    """Write ``motion`` as ``output``, with a markers sidecar beside a BVH."""
    data = to_take(motion, template)
    device_records = [r for r in template.raw if r.device != ANALOG_DEVICE]
    if device_records and not motion.raw_applies:
        devices = ", ".join(sorted({record.device for record in device_records}))
        print(
            f"capd: note: {output}: {len(device_records)} raw records ({devices}) are not carried: "
            "the operation changed the timeline they were recorded on",
            file=sys.stderr,
        )
    warnings: list[str] = []
    try:
        save(data, output, ConvertOptions(force=force), warnings=warnings)
        for warning in warnings:
            print(f"capd: note: {output}: {warning}", file=sys.stderr)
        kind = file_format(output)
        sidecar = sidecar_name(output)
        if kind == "bvh" and (motion.markers or Path(sidecar).exists()):
            write_text_atomically(sidecar, format_sidecar(motion.markers), force=True)
        elif kind == "c3d" and motion.markers and not load(output).header.markers:
            print(
                f"capd: note: {output}: the C3D writer stored no events; {len(motion.markers)} markers lost",
                file=sys.stderr,
            )
    except OSError as error:
        raise FormatError(output, f"cannot write: {error.strerror or error}") from error


def first_file(recipe: Recipe, name: str) -> str:
    """The file whose skeleton and source the node's result keeps (its first operand's, down the tree)."""
    item = recipe.nodes[name].inputs[0]
    return first_file(recipe, item) if item in recipe.nodes else item


def _run(recipe: Recipe, library: Library, output: str, force: bool, where: str, *, progress: Any = None) -> Motion:
    from capd.motion.recipe import evaluate, files  # noqa: PLC0415 - see _one_node

    inputs = [library.path(f) for f in files(recipe, where)]
    check_output(output, inputs, force)
    notes: list[str] = []
    motion = evaluate(recipe, library.load, where, progress, notes)
    for note in notes:
        print(f"capd: note: {note}", file=sys.stderr)
    write_result(motion, library.takes[first_file(recipe, recipe.result)], output, force)
    print(
        f"wrote {output}: {motion.frame_count} frames at {motion.rate_hz:g} Hz, {len(motion.names)} channels, "
        f"{len(motion.markers)} markers",
        file=sys.stderr,
    )
    return motion


def _one_node(op: str, inputs: list[str], params: dict[str, Any]) -> Recipe:
    """The recipe of one command line. The library is imported when a motion command runs, not
    when the parser is built: its operations pull in scipy.signal and scipy.interpolate (seconds
    on a busy machine), and every capd command builds this parser."""
    from capd.motion.recipe import single  # noqa: PLC0415 - the reason is above

    return single(op, inputs, params)


def run_op(args: argparse.Namespace) -> int:
    recipe = _one_node(args.op, args.inputs, args.build(args))
    _run(recipe, Library(args), args.output, args.force, f"capd motion {args.op}")
    return 0


def run_compose(args: argparse.Namespace) -> int:
    path = Path(args.recipe)
    try:
        document = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as error:
        raise FormatError(str(path), f"cannot read: {error}") from error
    except tomllib.TOMLDecodeError as error:
        raise FormatError(str(path), f"not a readable recipe: {error}") from None
    from capd.motion.recipe import parse_recipe  # noqa: PLC0415 - see _one_node

    recipe = parse_recipe(document, str(path))
    output = args.output
    if output is None:
        if recipe.output is None:
            raise UsageError(f"{path}: the recipe names no output; give one with -o OUT")
        output = str(path.parent / recipe.output)
    bar = ProgressBar(f"compose {path.name}")
    finished = False

    def progress(done: int, total: int, node: str) -> None:
        nonlocal finished
        bar(done, total)
        if done == total and not finished:
            finished = True
            bar.finish()

    try:
        _run(recipe, Library(args, path.parent), output, args.force, str(path), progress=progress)
    finally:
        if not finished:
            bar.finish()  # an error stopped the work: end the bar's line before its message
    return 0


def run_mark(args: argparse.Namespace) -> int:
    name = args.inputs[0]
    library = Library(args)
    if args.output is not None:
        params = {
            "add": [{"name": m.name, "time_s": m.time_s} for m in args.add] or None,
            "remove": args.remove or None,
        }
        motion = _run(_one_node("mark", [name], params), library, args.output, args.force, "capd motion mark")
    else:
        motion = library.load(name)
        for removed in args.remove:
            motion = remove_markers(motion, removed)
        motion = add_markers(motion, args.add)
        if args.add or args.remove:
            _mark_in_place(library.path(name), library.takes[name], motion)
    if args.list or not (args.add or args.remove):
        for marker in motion.markers:
            print(f"{marker.name}\t{marker.time_s:.6f}")
    return 0


def _mark_in_place(path: str, data: TakeData, motion: Motion) -> None:
    kind = file_format(path)
    if kind in SIDECAR_FORMATS:
        write_text_atomically(sidecar_name(path), format_sidecar(motion.markers), force=True)
    elif kind == "take":
        data.header.markers = list(motion.markers)
        write_take(path, data, force=True)
    else:
        raise UsageError(f"{path}: a {kind} file is not rewritten in place; write the marked copy with -o OUT")
