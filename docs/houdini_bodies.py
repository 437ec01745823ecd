"""Houdini: a Python SOP after a File SOP that reads `$HIP/out/bodies/NAME.ply` (issue 25).

Places the body's file (body frame: centre of mass at the origin) at the current frame's pose
from the run's manifest: x = R(q) x_file + p, q the unit quaternion [w, x, y, z] and p the centre
of mass. Set RUN and NAME (or promote them as parameters).
"""

import json

import hou

RUN = hou.expandString("$HIP/out")
NAME = "ball"

node = hou.pwd()
geo = node.geometry()
frame = int(hou.frame())
manifest = json.load(open(f"{RUN}/manifest.json"))
entry = next(e for e in manifest["frames"] if e["frame"] == frame)
pose = entry["bodies"][NAME]
w, x, y, z = pose["orientation"]
p = list(pose["position"]) + [0.0] * (3 - len(pose["position"]))
r = hou.Quaternion(x, y, z, w).extractRotationMatrix3()  # hou's order: (x, y, z, w)
m = hou.Matrix4(r) * hou.hmath.buildTranslate(hou.Vector3(p))
geo.transform(m)
