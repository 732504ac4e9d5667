"""Checks that capd's BVH files import in Blender's own BVH importer; not a capd module.

Run with plain Python, it writes capd BVH files from the shared takes (BVH and ASF/AMC sources),
runs ``blender -b --python-exit-code 1 -P`` this same file on each, and prints what Blender
found: the joints (bones), the frame count, and how far Blender's bone heads are from capd's own
forward kinematics. Run inside Blender (``-P bench/blender_bvh_check.py -- FILE.bvh``), it
imports FILE with ``bpy.ops.import_anim.bvh`` and prints one ``BLENDER_BVH {json}`` line.

Debian 12's Blender 3.4 importer opens files with mode ``'rU'``, which Python 3.11 refuses; the
importer module's ``open`` is wrapped to drop the ``U``: the parsing is still Blender's own.

    .venv/bin/python bench/blender_bvh_check.py [--blender PATH] [FILE.bvh|FILE.amc ...]
"""

from __future__ import annotations

import argparse
import builtins
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

MARK = "BLENDER_BVH "
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"


def inside_blender(path: str) -> None:
    """Import ``path`` with Blender's importer; print bones, frame count and bone heads."""
    import bpy  # type: ignore[import-not-found]  # noqa: PLC0415 - exists only inside Blender
    from io_anim_bvh import import_bvh  # type: ignore[import-not-found]  # noqa: PLC0415

    def open_without_universal_newlines(file: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        return builtins.open(file, mode.replace("U", ""), *args, **kwargs)

    import_bvh.open = open_without_universal_newlines
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.import_anim.bvh(filepath=path, update_scene_duration=True)
    armatures = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    if result != {"FINISHED"} or len(armatures) != 1:
        print(MARK + json.dumps({"error": f"import returned {result}, {len(armatures)} armatures"}))
        sys.exit(1)
    armature = armatures[0]
    start, end = (round(v) for v in armature.animation_data.action.frame_range)
    heads: dict[str, list[list[float]]] = {}
    for frame in (start, end):
        bpy.context.scene.frame_set(frame)
        for bone in armature.pose.bones:
            heads.setdefault(bone.name, []).append(list(armature.matrix_world @ bone.head))
    report = {"bones": [b.name for b in armature.data.bones], "frames": end - start + 1, "heads": heads}
    print(MARK + json.dumps(report))


def run_blender(blender: str, bvh: Path) -> dict[str, Any]:
    """Blender's report on ``bvh`` (raises RuntimeError with Blender's output on failure)."""
    command = [blender, "-b", "--factory-startup", "--python-exit-code", "1", "-P", __file__, "--", str(bvh)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    lines = [line for line in done.stdout.splitlines() if line.startswith(MARK)]
    if done.returncode != 0 or not lines:
        raise RuntimeError(f"blender failed ({done.returncode}):\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    report: dict[str, Any] = json.loads(lines[-1][len(MARK) :])
    return report


def check(blender: str, source: Path, folder: Path) -> dict[str, Any]:
    """Convert ``source`` to a capd BVH, import it in Blender, compare with capd's FK."""
    import numpy as np  # noqa: PLC0415 - plain Python side only

    from capd.formats.convert import ConvertOptions, convert, load  # noqa: PLC0415

    bvh = folder / f"{source.stem}.capd.bvh"
    convert(str(source), str(bvh), ConvertOptions(force=True))
    report = run_blender(blender, bvh)
    take = load(bvh)
    names = take.header.layout.names
    # Blender keeps the file's units (cm here) and turns Y up into Z up as capd does.
    scale = 1.0 / 0.01
    worst = 0.0
    for name, heads in report["heads"].items():
        column = names.index(name)
        for row, frame in zip(heads, (0, len(take.frames) - 1), strict=True):
            expected = take.frames.positions[frame, column] * scale
            worst = max(worst, float(np.abs(np.asarray(row) - expected).max()))
    return {
        "file": source.name,
        "joints_in_capd": len(names),
        "bones_in_blender": len(report["bones"]),
        "same_joint_names": sorted(report["bones"]) == sorted(names),
        "frames_in_capd": len(take.frames),
        "frames_in_blender": report["frames"],
        "largest_head_difference_cm": worst,
    }


def main() -> int:
    if "--" in sys.argv:
        inside_blender(sys.argv[sys.argv.index("--") + 1])
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path)
    parser.add_argument("--blender", default=shutil.which("blender"), help="the blender executable")
    args = parser.parse_args()
    if not args.blender:
        print("blender not found (apt-get install blender)", file=sys.stderr)
        return 2
    files = args.files or sorted(SHARED.glob("*.bvh")) + sorted(SHARED.glob("*.amc"))
    with tempfile.TemporaryDirectory() as folder:
        for source in files:
            result = check(args.blender, source, Path(folder))
            print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
