"""Play a pbf frame sequence in Blender: one object whose mesh follows the timeline.

In Blender's Scripting workspace open this file, set PATTERN, and Run Script (or:
blender --python docs/blender_sequence.py -- '/path/to/out/surface_{:04d}.ply'). Timeline frame
F shows the file numbered F; pbf's y-up frame is turned into Blender's z-up one. Works with
frame_NNNN.ply (vertices only: add a Geometry Nodes "Mesh to Points" to render them as
spheres) and surface_NNNN.ply (triangles, shade smooth). Blender's PLY importer is used for
every file, the same as File > Import > Stanford PLY.
"""

import math
import os
import sys

import bpy

PATTERN = "/path/to/out/surface_{:04d}.ply"
if "--" in sys.argv and len(sys.argv) > sys.argv.index("--") + 1:
    PATTERN = sys.argv[sys.argv.index("--") + 1]


def load_mesh(path):
    before = set(bpy.data.objects)
    if bpy.app.version >= (3, 6, 0):
        bpy.ops.wm.ply_import(filepath=path)
    else:
        bpy.ops.import_mesh.ply(filepath=path)
    (obj,) = set(bpy.data.objects) - before
    mesh = obj.data
    bpy.data.objects.remove(obj)
    for poly in mesh.polygons:
        poly.use_smooth = True
    return mesh


def show_frame(scene, *_):
    path = PATTERN.format(scene.frame_current)
    obj = bpy.data.objects.get("pbf")
    if obj is None or not os.path.exists(path):
        return
    old = obj.data
    obj.data = load_mesh(path)
    for m in old.materials:
        obj.data.materials.append(m)
    if old.users == 0:
        bpy.data.meshes.remove(old)


if "pbf" not in bpy.data.objects:
    obj = bpy.data.objects.new("pbf", bpy.data.meshes.new("pbf"))
    obj.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    bpy.context.scene.collection.objects.link(obj)
bpy.app.handlers.frame_change_post[:] = [h for h in bpy.app.handlers.frame_change_post
                                         if h.__name__ != "show_frame"]
bpy.app.handlers.frame_change_post.append(show_frame)
show_frame(bpy.context.scene)
