"""Place a pbf run's obstacles in Blender, moving and turning with the timeline.

In Blender's Scripting workspace open this file, set RUN to the run folder, and Run Script (or:
blender --python docs/blender_obstacles.py -- /path/to/out). Each obstacles/NAME.ply listed in
manifest.json is imported once (its vertices are the obstacle at t = 0) as the object
"pbf_NAME", a child of the empty "pbf_obstacles", which turns pbf's y-up frame into Blender's
z-up one (+90 degrees about X, as docs/blender_sequence.py turns the fluid). A moving obstacle
is keyed at every frame of the manifest: in pbf frame F it is R x + T of its file's vertices x,
T = obstacle_translation (2D: z = 0) as the object's location and R = obstacle_rotation, a unit
quaternion (w, x, y, z), as its rotation_quaternion. Timeline frame F shows pbf frame F.
Rerunning the script re-keys the same objects.
"""

import json
import math
import os
import sys

import bpy

RUN = "/path/to/out"
if "--" in sys.argv and len(sys.argv) > sys.argv.index("--") + 1:
    RUN = sys.argv[sys.argv.index("--") + 1]


def import_ply(path):
    before = set(bpy.data.objects)
    if bpy.app.version >= (3, 6, 0):
        bpy.ops.wm.ply_import(filepath=path)
    else:
        bpy.ops.import_mesh.ply(filepath=path)
    (obj,) = set(bpy.data.objects) - before
    return obj


with open(os.path.join(RUN, "manifest.json")) as f:
    manifest = json.load(f)
root = bpy.data.objects.get("pbf_obstacles")
if root is None:
    root = bpy.data.objects.new("pbf_obstacles", None)  # an empty
    bpy.context.scene.collection.objects.link(root)
root.rotation_euler = (math.radians(90.0), 0.0, 0.0)
for listed in manifest.get("obstacles", []):
    name = listed["name"]
    obj = bpy.data.objects.get("pbf_" + name)
    if obj is None:
        obj = import_ply(os.path.join(RUN, listed["file"]))
        obj.name = "pbf_" + name
    obj.parent = root
    obj.rotation_mode = "QUATERNION"
    obj.animation_data_clear()
    obj.location, obj.rotation_quaternion = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
    if not listed.get("moving"):
        continue
    for entry in manifest["frames"]:
        t = entry["obstacle_translation"][name]
        obj.location = (list(t) + [0.0])[:3]
        obj.keyframe_insert("location", frame=entry["frame"])
        if name in entry.get("obstacle_rotation", {}):
            obj.rotation_quaternion = entry["obstacle_rotation"][name]
            obj.keyframe_insert("rotation_quaternion", frame=entry["frame"])
