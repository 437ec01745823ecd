"""Render one pbf surface frame with Blender's Cycles (CPU), as the README's picture was made.

    blender -b --factory-startup --python docs/render_surface.py -- \
        DIR/surface_0045.ply OUT.png XMIN YMIN ZMIN XMAX YMAX ZMAX [PUSHER_X] [--size 960x540]

The tank (domain box, in pbf's coordinates: y up) is drawn as a wireframe and its floor as a
plane; PUSHER_X, if given, is the x of the moving x+ wall at that frame. pbf's y-up frame is
turned into Blender's z-up one by +90 degrees about x, as Blender's PLY importer leaves it.
"""

import math
import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1:]
size = (960, 540)
if "--size" in args:
    k = args.index("--size")
    size = tuple(int(v) for v in args[k + 1].split("x"))
    del args[k:k + 2]
ply, out = args[0], args[1]
lo = [float(v) for v in args[2:5]]
hi = [float(v) for v in args[5:8]]
pusher = float(args[8]) if len(args) > 8 else None

bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene


def to_blender(x, y, z):
    return (x, -z, y)


def material(name, rgb, roughness, alpha=1.0):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    bsdf = m.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*rgb, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    if alpha < 1.0:
        bsdf.inputs["Alpha"].default_value = alpha
        m.blend_method = "BLEND"
    return m


if bpy.app.version >= (3, 6, 0):
    bpy.ops.wm.ply_import(filepath=ply)
else:
    bpy.ops.import_mesh.ply(filepath=ply)
water = bpy.context.selected_objects[0]
water.rotation_euler = (math.radians(90.0), 0.0, 0.0)
for poly in water.data.polygons:
    poly.use_smooth = True
water.data.materials.append(material("water", (0.06, 0.32, 0.78), 0.08))


def box(name, a, b, wire, mat):
    (x0, y0, z0), (x1, y1, z1) = to_blender(*a), to_blender(*b)
    bpy.ops.mesh.primitive_cube_add(location=((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2))
    obj = bpy.context.active_object
    obj.name = name
    obj.scale = (abs(x1 - x0) / 2, abs(y1 - y0) / 2, abs(z1 - z0) / 2)
    if wire:
        mod = obj.modifiers.new("wire", "WIREFRAME")
        mod.thickness = 0.006
    obj.data.materials.append(mat)
    return obj


grey = material("tank", (0.25, 0.25, 0.27), 0.5)
box("tank", lo, hi, True, grey)
floor = material("floor", (0.8, 0.8, 0.78), 0.7)
box("floor", (lo[0] - 0.5, lo[1] - 0.02, lo[2] - 0.5), (hi[0] + 0.5, lo[1], hi[2] + 0.5), False,
    floor)
if pusher is not None:
    box("pusher", (pusher, lo[1], lo[2]), (pusher + 0.01, hi[1], hi[2]), False,
        material("pusher", (0.95, 0.55, 0.1), 0.4))

centre = to_blender((lo[0] + hi[0]) / 2, lo[1] + 0.3 * (hi[1] - lo[1]), (lo[2] + hi[2]) / 2)
span = max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])
target = bpy.data.objects.new("target", None)
target.location = centre
scene.collection.objects.link(target)
cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
cam.location = (centre[0] + 0.6 * span, centre[1] - 1.75 * span, centre[2] + 0.9 * span)
track = cam.constraints.new("TRACK_TO")
track.target = target
track.track_axis = "TRACK_NEGATIVE_Z"
track.up_axis = "UP_Y"
scene.collection.objects.link(cam)
scene.camera = cam

sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
sun.data.energy = 3.0
sun.rotation_euler = (math.radians(40.0), math.radians(15.0), math.radians(30.0))
scene.collection.objects.link(sun)
world = bpy.data.worlds.new("world")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.75, 0.8, 0.85, 1.0)
world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.8
scene.world = world

scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = 48
scene.cycles.use_denoising = False
scene.render.resolution_x, scene.render.resolution_y = size
scene.render.resolution_percentage = 100
scene.render.image_settings.file_format = "PNG"
scene.render.filepath = out
bpy.ops.render.render(write_still=True)
