"""Blender: import each rigid body's file once and key its pose per frame (issue 25).

Run in the Scripting workspace with RUN set to a pbf output folder. Each `bodies/NAME.ply` is in
the body's own frame (centre of mass at the origin); frame f of the run places it at the
manifest's `position` with rotation `orientation` (unit quaternion w, x, y, z). pbf's y is up,
Blender's z: the bodies are parented to an empty turned +90 degrees about X, as
docs/blender_obstacles.py does for obstacles.
"""

import json
import math
from pathlib import Path

import bpy

RUN = Path("/path/to/out")

manifest = json.loads((RUN / "manifest.json").read_text())
root = bpy.data.objects.new("pbf_bodies", None)
bpy.context.collection.objects.link(root)
root.rotation_euler = (math.radians(90.0), 0.0, 0.0)
for body in manifest.get("bodies", []):
    path = str(RUN / body["file"])
    if hasattr(bpy.ops.wm, "ply_import"):
        bpy.ops.wm.ply_import(filepath=path)
    else:
        bpy.ops.import_mesh.ply(filepath=path)
    obj = bpy.context.selected_objects[0]
    obj.name = body["name"]
    obj.parent = root
    obj.rotation_mode = "QUATERNION"
    for entry in manifest["frames"]:
        pose = entry["bodies"][body["name"]]
        p = list(pose["position"]) + [0.0] * (3 - len(pose["position"]))
        obj.location = p
        obj.rotation_quaternion = pose["orientation"]
        obj.keyframe_insert("location", frame=entry["frame"])
        obj.keyframe_insert("rotation_quaternion", frame=entry["frame"])
