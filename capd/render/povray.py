"""POV-Ray scenes of a motion, one ``.pov`` file per frame; text only, no rendering here.

Each scene has the camera of ``capd.render.scene.Camera`` (same position, target and horizontal
field of view, so a pixel of a render is where ``Camera.project`` says), a light, a checkered
floor at Z = 0, the skeleton as red spheres and cylinders and the markers as blue spheres
(filled ones orange). POV-Ray's axes are left-handed with Y up: capd's (x, y, z) is written as
<x, z, y>, which keeps the picture unmirrored. Render one with
``povray +Iframe_00000.pov +Oframe_00000.png +W640 +H480 -D``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capd.errors import FormatError
from capd.files import write_text_atomically
from capd.frame import FloatArray
from capd.render.scene import Camera, Scene
from capd.takes.model import ProgressCallback

JOINT_RADIUS_M = 0.03
BONE_RADIUS_M = 0.02
MARKER_RADIUS_M = 0.015


def _vector(point: FloatArray) -> str:
    return f"<{point[0]:.5f}, {point[2]:.5f}, {point[1]:.5f}>"


def scene_text(scene: Scene, camera: Camera, frame: int) -> str:
    """The POV-Ray 3.7 scene of one frame."""
    lines = [
        f"// capd: frame {frame} ({frame / scene.rate_hz:.3f} s)",
        "#version 3.7;",
        "global_settings { assumed_gamma 1.0 }",
        "background { color rgb <1, 1, 1> }",
        "camera {",
        "  perspective",
        f"  location {_vector(camera.position)}",
        f"  right x*{camera.width / camera.height:.6f}",
        "  up y",
        "  sky y",
        f"  angle {camera.fov_deg:.6f}",
        f"  look_at {_vector(np.asarray(camera.target))}",
        "}",
        f"light_source {{ {_vector(camera.position + np.array([0.0, 0.0, 3.0]))} color rgb <1, 1, 1> }}",
        "light_source { <0, 50, 0> color rgb <0.4, 0.4, 0.4> shadowless }",
        "plane { y, 0 pigment { checker color rgb <0.92, 0.92, 0.92> color rgb <0.8, 0.8, 0.8> scale 0.5 }"
        " finish { ambient 0.4 diffuse 0.6 } }",
        "#declare Bone = texture { pigment { color rgb <0.84, 0.15, 0.16> } finish { ambient 0.5 diffuse 0.6 } }",
        "#declare Marker = texture { pigment { color rgb <0.12, 0.47, 0.71> } finish { ambient 0.5 diffuse 0.6 } }",
        "#declare Filled = texture { pigment { color rgb <1.0, 0.5, 0.05> } finish { ambient 0.5 diffuse 0.6 } }",
    ]
    if scene.joints.shape[1]:
        joints, valid = scene.joints[frame], scene.joints_valid[frame]
        for point in joints[valid]:
            lines.append(f"sphere {{ {_vector(point)}, {JOINT_RADIUS_M} texture {{ Bone }} }}")
        for a, b in scene.bones:
            if valid[a] and valid[b] and np.linalg.norm(joints[a] - joints[b]) > 1e-6:
                lines.append(
                    f"cylinder {{ {_vector(joints[a])}, {_vector(joints[b])}, {BONE_RADIUS_M} texture {{ Bone }} }}"
                )
    if scene.markers.shape[1]:
        markers, seen, filled = scene.markers[frame], scene.markers_valid[frame], scene.markers_filled[frame]
        for point, is_filled in zip(markers[seen], filled[seen], strict=True):
            texture = "Filled" if is_filled else "Marker"
            lines.append(f"sphere {{ {_vector(point)}, {MARKER_RADIUS_M} texture {{ {texture} }} }}")
    return "\n".join(lines) + "\n"


def write_scenes(
    scene: Scene,
    camera: Camera,
    numbers: list[int],
    folder: Path,
    *,
    force: bool,
    progress: ProgressCallback | None = None,
) -> list[Path]:
    """``frame_00000.pov`` per frame into ``folder``; an existing file is refused unless ``force``."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"frame_{n:05d}.pov" for n in numbers]
    clash = next((p for p in paths if p.exists()), None)
    if clash is not None and not force:
        raise FormatError(str(clash), "exists already (use --force to overwrite)")
    for done, (path, frame) in enumerate(zip(paths, numbers, strict=True), start=1):
        write_text_atomically(path, scene_text(scene, camera, frame), force)
        if progress is not None:
            progress(done, len(numbers))
    return paths
