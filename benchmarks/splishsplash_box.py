"""The reference solver's side of reference_box.py: SPlisHSPlasH's floating box (or sinking sphere).

Runs under an interpreter that has PyPI's pysplishsplash (2.19.0 measured), not pbf's: it is not a
dependency of pbf, only of this comparison. On this Debian image its bundled libGLdispatch must be
preloaded with its libGLX, or the import segfaults:

    python3.11 -m venv /tmp/splash && /tmp/splash/bin/pip install pysplishsplash==2.19.0 "numpy<2"
    L=/tmp/splash/lib/python3.11/site-packages/pysplishsplash.libs
    LD_PRELOAD=$L/libGLdispatch-64b28464.so.0.0.0:$L/libGLX-c14481bc.so.0.0.0 \\
        /tmp/splash/bin/python benchmarks/splishsplash_box.py --out /tmp/splash_box
        [--spacing 0.02] [--seconds 3] [--hold 1] [--density 500] [--height 0.1]
        [--sphere R --tank W --depth D]

The scene is reference_box.py's: a box 0.2 x H x 0.2 m (--height H) of --density kg/m^3 in a tank
0.8 x 0.5 x 0.8 m, water 0.28 m deep, spacing --spacing (SPlisHSPlasH's particle radius is half of
it). Solver: DFSPH (density error 0.05 %, divergence error 0.1 %, CFL factor 0.5), the walls and the
body as volume maps (Bender et al. 2019), standard viscosity --viscosity (water's by default), the
body moved by SPlisHSPlasH's own dynamic boundary simulator (which integrates the fluid's forces and
torques on it).

Two things SPlisHSPlasH needs that pbf does not, both found by running it: fluid seeded a
spacing off the side walls blows apart at the tank's vertical edges in the first step (4-6 m/s),
so the block is seeded two spacings off them and the tank settles first, for --hold seconds, with
the body held in the air and the viscosity raised to --settle-viscosity (with water's, the waves
that seeding starts still run at the release and move the heave's period by 13 % between a
release after 1 and after 2 s); and a body put next to the fluid from one step to the next is kicked
away (4.5 m/s up), so over the last 0.3 s of the hold the body is lowered smoothly (its velocity
set with its position) to rest with its bottom one spacing over the settled top layer (half a
spacing over the free surface, taken as the far top layer's median height + spacing / 2, measured
when the lowering starts), and released. The sphere (--sphere) is released the same way, in a
tank --tank wide, water --depth deep.

Writes OUT/body.json: the level at the release, the heights of the particles under the body's
middle at the end (`under`), and per step after the release: t, position, velocity, angular
velocity, and the mesh's rotation matrix (row by row).
"""
import argparse
import json
import os
import sys

import numpy as np
import pysplishsplash as sph

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--spacing", type=float, default=0.02)
p.add_argument("--seconds", type=float, default=3.0, help="after the release")
p.add_argument("--hold", type=float, default=1.0, help="the tank settles this long first")
p.add_argument("--density", type=float, default=500.0)
p.add_argument("--height", type=float, default=0.1)
p.add_argument("--sphere", type=float, default=0.0, help="a sphere of this radius instead")
p.add_argument("--tank", type=float, default=0.8)
p.add_argument("--depth", type=float, default=0.28)
p.add_argument("--error", type=float, default=0.05, help="DFSPH's density error [%%]")
p.add_argument("--viscosity", type=float, default=1e-6,
               help="kinematic [m^2/s] after the release (its example scenes' 0.01 is 10^4 times "
                    "water's)")
p.add_argument("--settle-viscosity", type=float, default=0.01,
               help="kinematic [m^2/s] while the tank settles, before the release")
p.add_argument("--out", required=True)
a = p.parse_args()
models = os.path.join(os.path.dirname(sys.executable), "data", "models")
T, D, d = a.tank, a.depth, a.spacing
B, H = 0.2, a.height
half = a.sphere or H / 2
held = [T / 2, 0.45 - half, T / 2]
if a.sphere:
    R = a.sphere
    body = {"geometryFile": os.path.join(models, "sphere.obj"), "scale": [R, R, R],
            "collisionObjectType": 1, "collisionObjectScale": [R, R, R]}
    res = [max(20, int(4 * R / d))] * 3
else:
    body = {"geometryFile": os.path.join(models, "UnitBox.obj"), "scale": [B, H, B],
            "collisionObjectType": 2, "collisionObjectScale": [B, H, B]}
    res = [max(20, int(2 * x / d)) for x in (B, H, B)]
scene = {
    "Configuration": {
        "particleRadius": d / 2, "numberOfStepsPerRenderUpdate": 1, "simulationMethod": 4,
        "gravitation": [0, -9.81, 0], "cflMethod": 1, "cflFactor": 0.5, "cflMaxTimeStepSize": 0.005,
        "boundaryHandlingMethod": 2, "stopAt": a.hold + a.seconds, "enablePartioExport": False,
        "enableRigidBodyExport": False,
        "DFSPH": {"minIterations": 2, "maxIterations": 100, "maxError": a.error,
                  "maxIterationsV": 100, "maxErrorV": 0.1, "enableDivergenceSolver": True}},
    "Simulation": {"timeStepSize": 0.005, "maxIter": 5, "maxIterVel": 5, "velocityUpdateMethod": 0,
                   "contactTolerance": d, "contactStiffnessRigidBody": 1.0,
                   "contactStiffnessParticleRigidBody": 100.0},
    "Materials": [{"id": "Fluid", "density0": 1000, "viscosityMethod": 1, "colorMapType": 1,
                   "Standard viscosity": {"viscosity": a.settle_viscosity}}],
    "RigidBodies": [
        {"id": 1, "geometryFile": os.path.join(models, "UnitBox.obj"),
         "translation": [T / 2, 0.25, T / 2], "rotationAxis": [1, 0, 0], "rotationAngle": 0,
         "scale": [T, 0.5, T], "isDynamic": False, "isWall": True, "restitution": 0.6,
         "friction": 0.0, "collisionObjectType": 2, "collisionObjectScale": [T, 0.5, T],
         "invertSDF": True, "mapInvert": True, "mapThickness": 0.0,
         "mapResolution": [int(T / 0.02), 25, int(T / 0.02)]},
        dict(body, id=2, isDynamic=True, density=a.density, translation=held,
             rotationAxis=[1, 0, 0], rotationAngle=0, restitution=0.6, friction=0.2,
             mapInvert=False, mapThickness=0.0, mapResolution=res)],
    # SPlisHSPlasH seeds a block at start + k spacings, k >= 1: here two spacings off the side walls
    # and one off the floor, the top layer at D
    "FluidBlocks": [{"denseMode": 0, "start": [d, 0, d], "end": [T - d, D + d, T - d]}],
}
os.makedirs(a.out, exist_ok=True)
path = os.path.join(a.out, "scene.json")
with open(path, "w") as f:
    json.dump(scene, f, indent=1)
base = sph.Exec.SimulatorBase()
base.init(sceneFile=path, useGui=False, stopAt=a.hold + a.seconds, outputDir=a.out,
          useCache=False, initialPause=False)
state = {"released": False, "rows": []}
zero = np.zeros(3, dtype=np.float32)


def fluid(fm, get):
    return np.array([list(get(i)) for i in range(fm.numActiveParticles())])


def place(rb, position, vy):
    rb.setPosition(np.array(position, dtype=np.float32))
    rb.setVelocity(np.array([0, vy, 0], dtype=np.float32))
    rb.setAngularVelocity(zero)
    rb.setRotation(state["q0"])


def step():
    sim = sph.Simulation.getCurrent()
    t = sph.TimeManager.getCurrent().getTime()
    rb = sim.getBoundaryModel(1).getRigidBodyObject()
    if "q0" not in state:
        # getRotation is the orientation of the body's principal axes, not of its mesh: it is held
        # at the value it starts with, and the mesh's world rotation is what is recorded
        state["q0"] = np.array(rb.getRotation(), dtype=np.float32).ravel()
    if not state["released"]:
        lower = 0.3  # seconds to lower the box to its release height, at the end of the hold
        if t < a.hold - lower:
            place(rb, held, 0.0)
            return
        if "target" not in state:
            fm = sim.getFluidModel(0)
            x = fluid(fm, fm.getPosition)
            far = (np.abs(x[:, 0] - T / 2) > 0.3 * T) | (np.abs(x[:, 2] - T / 2) > 0.3 * T)
            columns = far.sum() / round(D / d)
            level = float(np.median(np.sort(x[far, 1])[-int(columns):])) + d / 2
            state.update(level=level, t1=t, target=level + d / 2 + half)
        tau = min((t - state["t1"]) / lower, 1.0)
        drop = state["target"] - held[1]
        y = held[1] + drop * (1 - np.cos(np.pi * tau)) / 2
        if tau < 1.0:
            place(rb, [held[0], y, held[2]], drop * np.pi * np.sin(np.pi * tau) / (2 * lower))
            return
        place(rb, [held[0], y, held[2]], 0.0)
        fm = sim.getFluidModel(0)
        viscosity = fm.getViscosityBase()
        viscosity.setValueFloat(sph.Viscosity_Standard.VISCOSITY_COEFFICIENT, a.viscosity)
        state["viscosity_after_release"] = viscosity.getValueFloat(
            sph.Viscosity_Standard.VISCOSITY_COEFFICIENT)
        speed = float(np.linalg.norm(fluid(fm, fm.getVelocity), axis=1).max())
        state.update(released=True, t0=t, particles=int(fm.numActiveParticles()),
                     fluid_speed_at_release=speed)
        print(f"released at {t:.4f} s: level {state['level']:.4f} m, fluid's top speed "
              f"{speed:.3f} m/s, viscosity now {state['viscosity_after_release']:g} m^2/s",
              flush=True)
        return
    if t - state["t0"] >= a.seconds - 0.01 and "under" not in state:
        # the particles under the body's middle at the end: the layers a sinking body rests on
        fm = sim.getFluidModel(0)
        x = fluid(fm, fm.getPosition)
        c = np.asarray(rb.getPosition()).ravel()
        near = np.hypot(x[:, 0] - c[0], x[:, 2] - c[2]) < half / 2
        state["under"] = sorted(float(v) for v in x[near & (x[:, 1] < c[1]), 1])
    state["rows"].append([t - state["t0"], *map(float, rb.getPosition()),
                          *map(float, rb.getVelocity()), *map(float, rb.getAngularVelocity()),
                          *map(float, np.asarray(rb.getWorldSpaceRotation()).ravel())])


base.setTimeStepCB(step)
base.initSimulation()
base.runSimulation()
base.cleanup()
with open(os.path.join(a.out, "body.json"), "w") as f:
    json.dump({"args": vars(a), **{k: v for k, v in state.items() if k != "q0"}}, f)
print(f"{len(state['rows'])} steps after the release written to {a.out}/body.json")
