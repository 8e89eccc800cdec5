"""Blender side of eval/check_export.py: import a GLB as a Blender user would, and report what came in.

    blender -b -noaudio --factory-startup --python eval/check_export_blender.py -- AVATAR.glb OUT_DIR

Writes OUT_DIR/blender.json: Blender's version, the armature's bone count, whether the mesh is
bound to it (an Armature modifier on it, vertex groups named after bones), every action with its
frame range, and for the first action the largest vertex displacement (metres, evaluated mesh,
Blender's Z-up frame) between its first and middle frames; and OUT_DIR/blender_frame_FFF.png,
Workbench renders of those two frames. Runs inside Blender's own Python (bpy), not diffav's.
"""

import json
import math
import sys
from pathlib import Path

import bpy
import numpy
from mathutils import Vector

# Debian's Blender 3.4 glTF importer uses numpy.bool, which Debian 12's numpy 1.24 no longer has
# (a deprecated alias of bool since numpy 1.20): give it back, for the importer only.
if not hasattr(numpy, "bool"):
    numpy.bool = bool


def evaluated_vertices(obj):
    deps = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(deps)
    mesh = ev.to_mesh()
    world = ev.matrix_world
    out = [world @ v.co for v in mesh.vertices]
    ev.to_mesh_clear()
    return out


def render(path: Path, frame: int, mesh_obj) -> None:
    scene = bpy.context.scene
    scene.frame_set(frame)
    verts = evaluated_vertices(mesh_obj)
    lo = Vector((min(v.x for v in verts), min(v.y for v in verts), min(v.z for v in verts)))
    hi = Vector((max(v.x for v in verts), max(v.y for v in verts), max(v.z for v in verts)))
    centre, height = (lo + hi) / 2, hi.z - lo.z
    cam_data = bpy.data.cameras.new("check_camera")
    cam_data.lens_unit = "FOV"
    cam_data.angle = math.radians(35.0)
    cam = bpy.data.objects.new("check_camera", cam_data)
    scene.collection.objects.link(cam)
    # glTF's front (+Z) is Blender's -Y after the importer's Y-up to Z-up turn: look from -Y.
    dist = 0.62 * height / math.tan(cam_data.angle / 2)
    cam.location = centre + Vector((0.0, -dist, 0.1 * height))
    cam.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.color_type = "TEXTURE"
    scene.display.shading.light = "STUDIO"
    scene.render.resolution_x, scene.render.resolution_y = 384, 512
    scene.render.film_transparent = False
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    bpy.data.objects.remove(cam)


def main() -> None:
    argv = sys.argv[sys.argv.index("--") + 1:]
    glb, out = Path(argv[0]), Path(argv[1])
    out.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(glb))
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    report = {"blender": bpy.app.version_string, "file": str(glb), "armatures": len(arms), "meshes": len(meshes)}
    if arms and meshes:
        arm, mesh = arms[0], meshes[0]
        bones = {b.name for b in arm.data.bones}
        report["bones"] = len(bones)
        report["bound"] = any(m.type == "ARMATURE" and m.object == arm for m in mesh.modifiers)
        report["vertex_groups_named_after_bones"] = sum(g.name in bones for g in mesh.vertex_groups)
        report["vertices"] = len(mesh.data.vertices)
        report["actions"] = [{"name": a.name, "frame_range": [float(a.frame_range[0]), float(a.frame_range[1])]} for a in bpy.data.actions]
        if bpy.data.actions:
            action = bpy.data.actions[0]
            if arm.animation_data is None:
                arm.animation_data_create()
            arm.animation_data.action = action
            f0, f1 = (round(x) for x in action.frame_range)
            mid = (f0 + f1) // 2
            bpy.context.scene.frame_set(f0)
            a = evaluated_vertices(mesh)
            bpy.context.scene.frame_set(mid)
            b = evaluated_vertices(mesh)
            report["played"] = {"action": action.name, "frames": [f0, mid],
                                "max_displacement_m": max((p - q).length for p, q in zip(a, b))}
            for f in (f0, mid):
                render(out / f"blender_frame_{f:03d}.png", f, mesh)
            report["pictures"] = [f"blender_frame_{f:03d}.png" for f in (f0, mid)]
    (out / "blender.json").write_text(json.dumps(report, indent=1))
    print("check_export_blender:", json.dumps(report))


main()
