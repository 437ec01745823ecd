"""Run inside Blender: blender -b --factory-startup --python tests/blender_count.py -- PLY...

Imports each PLY with Blender's own Stanford PLY importer (File > Import > Stanford PLY) and
prints one JSON line per file: vertices, faces and the mesh's attribute names."""

import json
import sys

import bpy

for path in sys.argv[sys.argv.index("--") + 1:]:
    before = set(bpy.data.objects)
    if bpy.app.version >= (3, 6, 0):  # the built-in C++ importer (File > Import > Stanford PLY)
        bpy.ops.wm.ply_import(filepath=path)
    else:  # the io_mesh_ply add-on of Blender <= 3.5
        bpy.ops.import_mesh.ply(filepath=path)
    (obj,) = set(bpy.data.objects) - before
    mesh = obj.data
    print("PBF-BLENDER " + json.dumps({"file": path, "vertices": len(mesh.vertices),
                                       "faces": len(mesh.polygons),
                                       "attributes": sorted(a.name for a in mesh.attributes),
                                       "blender": bpy.app.version_string}), flush=True)
