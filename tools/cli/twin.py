"""``rvm2 snapshot``: render both twin cameras and save them, plain and annotated.

Writes into ``--out``: ``camera1.png``, ``camera2.png`` (what the vision pipeline would
get), ``camera1_annotated.png``, ``camera2_annotated.png`` (ground-truth projections as
white crosses, colour-blob detections as circles) and ``truth.txt``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from kb.atomicfile import write_atomic
from tools.cli import options
from tools.cli.common import UsageError, former_names
from tools.rundir import write_image

#: Drawing colours (BGR) and sizes of the annotations.
TRUTH_BGR = (255, 255, 255)
GRIPPER_BGR = (60, 220, 60)
OBJECT_BGR = (0, 140, 255)
CROSS_PX = 14


def register(sub: argparse._SubParsersAction) -> None:
    """Add this module's subcommands to `rvm2`."""
    p = sub.add_parser("snapshot", description="Render both twin cameras and save the images, plain and annotated.")
    p.add_argument("--scene", default=None, help="scene TOML file (default: the packaged default scene)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--model", default=None, help="robot model: RV-M2 (default), RV-M1 or a TOML file")
    p.add_argument("--seed", type=options.seed, default=1, help="seed of the random object placement (default 1)")
    p.add_argument("--joints", default=None,
                   help="arm pose: five joint angles 'w,s,e,p,r' in degrees, or 'hover' (default: above the object)")
    p.add_argument("--no-noise", action="store_true", help="render without pixel noise")
    p.set_defaults(func=run_snapshot)
    _register_twin(sub)


def _register_twin(sub: argparse._SubParsersAction) -> None:
    """Add ``rvm2 twin urdf``."""
    p = sub.add_parser("twin", help="the twin's robot description for viewers",
                       description="The twin's robot description, so viewers (Foxglove, Rerun, RViz) draw the arm "
                                   "from an exported recording's /joint_states.")
    tsub = p.add_subparsers(dest="twin_command", metavar="COMMAND")
    tsub.required = True
    u = tsub.add_parser("urdf", help="write the arm's URDF with its gripper and marker",
                        description="Write the twin's URDF (the arm from the robot model, the gripper and the marker "
                                    "sphere from the scene) to FILE, and the marker's mesh (marker.obj) beside it. "
                                    "Joint names and signs are those of an export's JointState messages.")
    u.add_argument("--out-file", dest="out", default=None, metavar="FILE",
                   help="the URDF file to write (marker.obj goes beside it); required")
    former_names(u, "--out", dest="out")  # the spelling; --out names a folder elsewhere
    u.add_argument("--scene", default=None, help="scene TOML file (default: the packaged default scene)")
    u.add_argument("--model", default=None, help="robot model: RV-M2 (default), RV-M1 or a TOML file")
    u.set_defaults(func=run_urdf)


def run_urdf(args: argparse.Namespace) -> int:
    from movemaster.model import get_model
    from sim_twin.twin.scene import get_scene
    from sim_twin.twin.urdf import MARKER_MESH, MM, arm_urdf, sphere_obj

    if getattr(args, "out", None) is None:
        raise UsageError("twin urdf: --out-file FILE is required")
    model, scene = get_model(args.model), get_scene(args.scene)
    target = Path(args.out)
    if target.is_dir():
        raise ValueError(f"--out-file {target} is a folder: name the URDF file to write")
    target.parent.mkdir(parents=True, exist_ok=True)
    mesh = target.with_name(MARKER_MESH)
    write_atomic(mesh, sphere_obj(scene.marker.radius_mm * MM))
    write_atomic(target, arm_urdf(model, scene) + "\n")
    print(f"wrote {target} ({model.name}) and its marker mesh {mesh}")
    return 0


def _annotate(image, gt_uv, det_uv, det_area: int, colour, label: str):  # type: ignore[no-untyped-def]
    import cv2

    if gt_uv is not None:
        u, v = gt_uv
        cv2.drawMarker(image, (int(round(u)), int(round(v))), TRUTH_BGR, cv2.MARKER_CROSS, CROSS_PX, 1)
    if det_uv is not None:
        r = max(4, int(round(math.sqrt(max(det_area, 1) / math.pi))) + 3)
        cv2.circle(image, (int(round(det_uv[0] * 16)), int(round(det_uv[1] * 16))), r * 16, colour, 1, cv2.LINE_AA, 4)
        text = f"{label} det ({det_uv[0]:.1f},{det_uv[1]:.1f})"
    else:
        text = f"{label}: not detected"
    if gt_uv is not None:
        text += f" truth ({gt_uv[0]:.1f},{gt_uv[1]:.1f})"
    return text


def run_snapshot(args: argparse.Namespace) -> int:
    import cv2

    from sim_twin.twin import Twin
    from sim_twin.twin.placement import hover_height_mm, vertical_ik
    from sim_twin.twin.truth import ground_truth
    from vision.config import default_gripper, default_object
    from vision.detect import detect

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with Twin(args.model, args.scene, seed=args.seed) as twin:
        if args.joints and args.joints != "hover":
            joints = [float(v) for v in args.joints.split(",")]
            if len(joints) != 5:
                raise UsageError("--joints needs five comma-separated angles")
            twin.model.check_joints(joints, margin=0.0)
            twin.set_joints(joints)
        else:
            x, y, _ = twin.object_position_mm()
            hover = vertical_ik(twin.model, x, y, hover_height_mm(twin.scene))
            if hover is None:
                raise ValueError(f"the object at ({x:.0f}, {y:.0f}) has no hover pose")
            twin.set_joints(hover)
        gt = ground_truth(twin)
        lines = [f"scene {twin.scene.origin}", f"model {twin.model.name}",
                 f"joints {', '.join(f'{j:.1f}' for j in twin.commanded_joints)}",
                 f"gripper {tuple(round(v, 1) for v in gt.gripper_mm)} mm", f"object {tuple(round(v, 1) for v in gt.object_mm)} mm"]
        for ci in range(2):
            image = twin.render(ci, noise=not args.no_noise)
            name = twin.scene.cameras[ci].name
            write_image(image, out / f"{name}.png")
            ann = image.copy()
            texts = []
            for target, truth, colour, config in (
                ("gripper", gt.gripper_blob_uv[ci] if gt.gripper.valid_in(ci) else None, GRIPPER_BGR, default_gripper()),
                ("object", gt.object.uv[ci], OBJECT_BGR, default_object()),
            ):
                det = detect(image, config)
                uv, area = (det.uv, det.area) if det.valid else (None, det.area)
                if not det.valid:
                    lines.append(f"{name} {target}: {det.kind}: {det.reason}")
                texts.append(_annotate(ann, truth, uv, area, colour, target))
            for k, text in enumerate(texts):
                cv2.putText(ann, text, (5, 16 + 16 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
            write_image(ann, out / f"{name}_annotated.png")
            lines += [f"{name}: {t}" for t in texts]
        write_atomic(out / "truth.txt", "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"images written to {out}")
    return 0
