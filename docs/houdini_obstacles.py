"""Place a pbf run's obstacle in Houdini for the current frame: the code of a Python SOP.

Put a File SOP on $HIP/out/obstacles/NAME.ply (its points are the obstacle at t = 0), append a
Python SOP, paste this file into its Code box, and set RUN and NAME. In pbf frame F the obstacle
is R x + T of its file's points x: T = obstacle_translation (2D: z = 0) and R =
obstacle_rotation, a unit quaternion (w, x, y, z), from that frame's entry in manifest.json.
Houdini is y up like pbf, and frame F shows frame_$F4.ply, as in the README. A static obstacle
(or a frame not in the manifest) is left as it is. Not tested: no Houdini was available.
(Without Python: a Transform SOP with its Translate from obstacle_translation, its Rotate from
obstacle_rotate, degrees about x, then y, then z, rotate order Rx Ry Rz, transform order
Scale Rot Trans, pivot at the origin.)
"""

import json

import hou

RUN = hou.expandString("$HIP/out")
NAME = "wheel"

geo = hou.pwd().geometry()
with open(RUN + "/manifest.json") as f:
    frames = {e["frame"]: e for e in json.load(f)["frames"]}
entry = frames.get(int(round(hou.frame())), {})
t = entry.get("obstacle_translation", {}).get(NAME)
if t is not None:
    w, x, y, z = entry.get("obstacle_rotation", {}).get(NAME, (1.0, 0.0, 0.0, 0.0))
    r = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    t = (list(t) + [0.0])[:3]
    # Houdini multiplies row vectors (p' = p M): M holds R transposed, then T in its last row.
    geo.transform(hou.Matrix4([[r[0][0], r[1][0], r[2][0], 0.0],
                               [r[0][1], r[1][1], r[2][1], 0.0],
                               [r[0][2], r[1][2], r[2][2], 0.0],
                               [t[0], t[1], t[2], 1.0]]))
