"""Water that comes and goes (issue 24): emitters, sinks and open faces, measured from the PLY
frames and the manifest. The mass flow against rho0 * speed * area, the books closing every
frame (initial + emitted - removed = present, the vertex count of each file), stable ids, no
particle inside the post or behind the nozzle, a jet falling on its parabola, an emitter under
water lifting the pool, a schedule that sleeps and wakes, a moving emitter, the budget (refused,
stopped, or emission stopped with a warning, and the frames independent of it), the bytes the
same across thread counts and through kill -9 + --resume, and bad input refused."""

import json
import math

import numpy as np
import pytest

from pbf_cli.io.ply import read_ply
from pbf_cli.sim.flow import LAYER_PITCH

from batch_helpers import assert_refused, killed_and_resumed_run_matches, pbf

# 2D, spacing 0.02 m: a segment emitter 0.1 m long (5 points a layer) on the x- wall.
TANK = """
[scene]
name = "flow_2d"
dimension = 2
frames = {frames}
fps = 30

[domain]
min = [0.0, 0.0]
max = [{width}, 0.6]
{open}
[fluid]
spacing = 0.02
{fluid}
[[emitter]]
name = "nozzle"
segment = {{ centre = {centre}, length = 0.1, normal = {normal} }}
{emitter}
{extra}
"""


def _scene(tmp_path, name="scene.toml", frames=12, width=1.0, open="", fluid="",
           centre="[0.0, 0.4]", normal="[1.0, 0.0]", emitter="speed = 1.0", extra=""):
    p = tmp_path / name
    p.write_text(TANK.format(frames=frames, width=width, open=open, fluid=fluid, centre=centre,
                             normal=normal, emitter=emitter, extra=extra))
    return p


def _run(scene, out, *args):
    result = pbf("run", scene, "--out", out, "-q", *args)
    assert result.exit_code == 0, result.output
    return json.loads((out / "manifest.json").read_text())


def _frame(out, k):
    return read_ply(out / f"frame_{k:04d}.ply")


# --------------------------------------------------------------------------- the flow
@pytest.fixture(scope="module")
def jet(tmp_path_factory):
    """1.2 s of a 1 m/s jet across an empty tank, no gravity: it flies straight on."""
    tmp = tmp_path_factory.mktemp("jet")
    scene = _scene(tmp, frames=36, width=1.6, extra="[solver]\ngravity = [0.0, 0.0]")
    return tmp / "out", _run(scene, tmp / "out")


def test_mass_flow_is_rest_density_times_speed_times_area(jet):
    """Particles counted in the frames, each of rest volume d^2 (the lattice it enters on):
    the flow over a second against rho0 * speed * length (the 2D area), within 2 % (it is
    1 / LAYER_PITCH of it, 0.5 % under, by design)."""
    out, manifest = jet
    d, rho0 = 0.02, 1000.0
    counts = {e["frame"]: len(_frame(out, e["frame"])["x"]) for e in manifest["frames"]}
    t0, t1 = 6, 36  # 0.2 s .. 1.2 s
    measured = (counts[t1] - counts[t0]) * d * d * rho0 / ((t1 - t0) / 30)
    assert measured == pytest.approx(rho0 * 1.0 * 0.1, rel=0.02), measured
    assert counts[0] == 0  # the scene starts with no fluid at all


def test_an_emitted_jet_keeps_its_lattice_at_rest_density_for_a_while(jet):
    """0.4 s on, the jet is the nozzle's lattice moving at its speed. (Later it fans out: so
    does a block of the same 5 lines seeded moving at 1 m/s in zero gravity, from ~0.6 s;
    the solver's, not the emitter's, noted in docs/decisions.md.)"""
    out, manifest = jet
    f = _frame(out, 12)
    assert np.ptp(f["y"]) < 0.08 + 0.002  # the cross-section stays the nozzle's (5 lines)
    assert np.all(np.abs(f["vx"] - 1.0) < 0.01) and np.all(np.abs(f["vy"]) < 0.01)
    centre = (np.abs(f["y"] - 0.4) < 0.005) & (f["x"] > f["x"].min() + 0.05) & \
        (f["x"] < f["x"].max() - 0.05)  # the middle line, away from the ends: a full kernel
    # layers enter LAYER_PITCH spacings apart: that much under rest density along the jet
    assert centre.sum() > 10 and np.all(np.abs(f["density"][centre] - 1000.0 / LAYER_PITCH) < 1.0)
    assert f["density"].max() < 1000.0
    assert max(e["max_compression"] for e in manifest["frames"]) < 0.012  # the peak bound


def test_a_jet_in_air_falls_on_a_parabola(tmp_path):
    """With gravity the first layer's centre follows x0 + v t, y0 - g t^2 / 2 until it nears
    the floor (it left the nozzle at the time its id first appears)."""
    out = tmp_path / "out"
    manifest = _run(_scene(tmp_path, frames=8), out)
    first_ids = np.arange(5)
    seen = None
    for e in manifest["frames"][1:]:
        f = _frame(out, e["frame"])
        sel = np.isin(f["id"], first_ids)
        if sel.sum() < 5:
            continue
        x, y = f["x"][sel].mean(), f["y"][sel].mean()
        if seen is None:  # its emission time from its x (it moves at 1 m/s along x)
            seen = e["time"] - (x - 0.01)
        t = e["time"] - seen
        assert x == pytest.approx(0.01 + t, abs=0.004), e["frame"]
        assert y == pytest.approx(0.4 - 0.5 * 9.81 * t * t, abs=0.004), e["frame"]
    assert seen is not None


@pytest.fixture(scope="module")
def channel(tmp_path_factory):
    """A channel: an inflow on the x- wall, the x+ face open, a sink and a post in the way."""
    tmp = tmp_path_factory.mktemp("channel")
    scene = _scene(tmp, "channel.toml", frames=30, open='open = ["x+"]', centre="[0.0, 0.05]",
                   fluid="[[fluid.block]]\nmin = [0.04, 0.0]\nmax = [1.0, 0.1]",
                   extra='[[sink]]\nname = "drain"\nbox = { min = [0.7, 0.0], max = [0.76, 0.03] }\n'
                         '[[sink]]\nname = "hole"\ncircle = { centre = [0.9, 0.0], radius = 0.03 }\n'
                         '[[obstacle]]\nname = "post"\ncircle = { centre = [0.4, 0.05], '
                         'radius = 0.04 }')
    return scene, tmp / "out", _run(scene, tmp / "out")


def test_the_books_close_every_frame_and_ids_are_stable(channel):
    """initial + emitted - removed = present, the count of each PLY; every id once; an
    emitted particle's id is new, a removed one's never comes back."""
    _, out, manifest = channel
    flow = manifest["flow"]
    initial, emitted, removed = flow["initial"], 0, 0
    gone: set = set()
    before = None
    for e in manifest["frames"]:
        emitted, removed = emitted + e["emitted"], removed + e["removed"]
        ids = _frame(out, e["frame"])["id"]
        assert len(ids) == e["particles"] == initial + emitted - removed, e["frame"]
        assert len(np.unique(ids)) == len(ids) and np.all(np.diff(ids) > 0)
        now = set(ids.tolist())
        if before is not None:
            assert len(now - before) == e["emitted"] and len(before - now) == e["removed"]
            assert not (now & gone)
            assert min(now - before, default=10**9) > max(before)  # new ids are new
            gone |= before - now
        before = now
    assert flow["emitted"] == emitted > 0 and flow["removed"] == removed > 0
    assert flow["present"] == initial + emitted - removed
    assert flow["removed_by"]["drain"] > 0 and flow["removed_by"]["open x+"] > 0
    assert flow["removed_by"]["hole"] > 0
    assert sum(flow["removed_by"].values()) == removed


def test_no_particle_inside_the_post_the_drain_or_behind_the_nozzle(channel):
    _, out, manifest = channel
    for e in manifest["frames"]:
        f = _frame(out, e["frame"])
        x, y = f["x"], f["y"]
        r = np.hypot(x - 0.4, y - 0.05)
        assert r.min() > 0.04  # never inside the post
        if e["frame"] > 0:  # the seeded lattice wedged between post and floor moves out
            assert r.min() >= 0.04 + 0.5 * 0.02 - 5e-4, e["frame"]  # contact kept
        assert not np.any((x > 0.7) & (x < 0.76) & (y < 0.03))
        assert np.hypot(x - 0.9, y).min() > 0.03
        assert x.min() >= 0.01 - 1e-6 and x.max() <= 1.0  # beyond x+ is removed


def test_an_emitter_under_water_lifts_the_pool(tmp_path):
    """Filling a tank from below: a nozzle in the floor facing up, under 0.1 m of water, keeps
    its scheduled flow (it pushes the pool up instead of stopping), and the pool is not
    compressed past the error target's peak bound."""
    out = tmp_path / "out"
    manifest = _run(_scene(tmp_path, frames=15, width=0.4, centre="[0.2, 0.0]",
                           normal="[0.0, 1.0]", emitter="speed = 0.3",
                           fluid="[[fluid.block]]\nmin = [0.0, 0.0]\nmax = [0.4, 0.1]"), out)
    frames = manifest["frames"]
    n0 = frames[0]["particles"]
    layers = math.floor(0.3 * 0.5 / (0.02 * LAYER_PITCH) + 1e-9)  # 0.5 s at 0.3 m/s
    assert frames[-1]["particles"] - n0 == 5 * layers
    # the pool's compression stays the error target's (0.1 % mean; the peak bound is the
    # last iteration's, a frame's own measure after it may be a little above)
    assert max(e["mean_compression"] for e in frames) < 0.0015
    assert max(e["max_compression"] for e in frames) < 0.02
    top = np.sort(_frame(out, 15)["y"])[-20:].mean()
    assert top > np.sort(_frame(out, 0)["y"])[-20:].mean() + 0.5 * 5 * layers * 0.02 ** 2 / 0.4


def test_nothing_flows_back_into_a_nozzle_in_the_middle_of_a_pool(tmp_path):
    """A free-standing nozzle under water, facing +x: from the first frame on no particle is
    over its footprint within the two spacings behind its surface (the fluid seeded there is
    put ahead of it), and the pool ahead is pushed on."""
    out = tmp_path / "out"
    manifest = _run(_scene(tmp_path, frames=8, width=0.6, centre="[0.3, 0.1]",
                           emitter="speed = 0.5",
                           fluid="[[fluid.block]]\nmin = [0.0, 0.0]\nmax = [0.6, 0.2]"), out)
    for e in manifest["frames"]:
        f = _frame(out, e["frame"])
        s, lateral = f["x"] - 0.3, f["y"] - 0.1
        behind = (s > -0.04) & (s < 0.01 - 1e-4) & (np.abs(lateral) <= 0.05)
        assert not behind.any(), (e["frame"], f["x"][behind][:5], f["y"][behind][:5])
    assert manifest["flow"]["emitted"] > 0


def test_a_speed_schedule_that_stops_and_wakes_up_again(tmp_path):
    out = tmp_path / "out"
    manifest = _run(_scene(tmp_path, frames=18, emitter="speed = [[0.0, 1.0], [0.2, 1.0], "
                                                        "[0.2001, 0.0], [0.4, 0.0], [0.4001, 1.0]]"),
                    out)
    emitted = {e["frame"]: e["emitted"] for e in manifest["frames"]}
    assert all(emitted[k] == 0 for k in range(8, 12))  # asleep 0.2..0.4 s
    assert sum(emitted[k] for k in range(13, 19)) > 0  # and awake again
    from pbf_cli.geometry.emitters import planned_count
    from pbf_cli.scene.parse import load_scene

    e = load_scene(tmp_path / "scene.toml").emitters[0]
    assert manifest["flow"]["emitted"] == planned_count(e, 0.02, 18 / 30, LAYER_PITCH)


def test_a_moving_emitter_lays_its_fluid_where_it_is(tmp_path):
    """A nozzle swept along the floor facing up: each layer enters over the nozzle's centre
    at the time it enters (its id first appears there)."""
    out = tmp_path / "out"
    scene = _scene(tmp_path, frames=9, centre="[0.1, 0.0]", normal="[0.0, 1.0]",
                   emitter="speed = 1.0\nkeyframes = [[0.0, [0.1, 0.0]], [0.3, [0.7, 0.0]]]")
    scene.write_text(scene.read_text().replace("centre = [0.1, 0.0], ", ""))
    manifest = _run(scene, out)
    seen: set = set()
    for e in manifest["frames"][1:]:
        f = _frame(out, e["frame"])
        new = ~np.isin(f["id"], list(seen))
        seen |= set(f["id"].tolist())
        if e["time"] <= 0.3 + 1e-9 and new.any():
            centre = 0.1 + 0.6 * min(e["time"] / 0.3, 1.0)
            assert abs(np.median(f["x"][new]) - centre) < 0.08, e["frame"]
    assert manifest["flow"]["emitted"] > 0


# --------------------------------------------------------------------------- the budget
def test_a_budget_the_schedule_must_exceed_is_refused_up_front(tmp_path):
    scene = _scene(tmp_path, fluid="max_particles = 40")
    assert_refused(scene, "fluid.max_particles", "more than the budget 40", tmp_path / "out")


def test_at_the_budget_the_run_stops_in_one_line_or_stops_emitting(tmp_path):
    drain = '[[sink]]\nbox = { min = [0.9, 0.0], max = [1.0, 0.05] }'
    scene = _scene(tmp_path, "stop.toml", fluid="max_particles = 40", extra=drain)
    result = pbf("run", scene, "--out", tmp_path / "a", "-q")
    assert result.exit_code == 1 and "fluid.max_particles = 40 is reached" in result.output
    assert "Traceback" not in result.output
    scene = _scene(tmp_path, "warn.toml", fluid='max_particles = 40\nwhen_full = "stop_emitting"',
                   extra=drain)
    result = pbf("run", scene, "--out", tmp_path / "b")
    assert result.exit_code == 0, result.output
    assert "warning: frame" in result.output and "the emitters stop" in result.output
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert max(e["particles"] for e in manifest["frames"]) <= 40
    assert manifest["flow"]["emitted"] == 40


def test_the_budget_changes_no_byte_of_the_frames(jet, tmp_path):
    """The fields' size (fluid.max_particles) is not physics: a larger one, the same bytes."""
    out, _ = jet
    scene = _scene(tmp_path, frames=36, width=1.6, fluid="max_particles = 5000",
                   extra="[solver]\ngravity = [0.0, 0.0]")
    _run(scene, tmp_path / "big")
    for k in (1, 12, 36):
        assert (tmp_path / "big" / f"frame_{k:04d}.ply").read_bytes() == \
            (out / f"frame_{k:04d}.ply").read_bytes()


def test_flow_frames_identical_across_threads_kill_resume_and_chunks(tmp_path):
    """Mid-emission and mid-removal: one thread, two threads killed (SIGKILL) after frame 5
    and resumed from a checkpoint (which holds the pistons and the books), and two farm
    chunks: the same bytes and the same books."""
    scene = _scene(tmp_path, frames=14, width=0.6, open='open = ["x+"]',
                   fluid="[[fluid.block]]\nmin = [0.1, 0.0]\nmax = [0.6, 0.06]",
                   extra="[output]\ncheckpoint_every = 2")
    a = killed_and_resumed_run_matches(scene, tmp_path, 15)
    flow = json.loads((a / "manifest.json").read_text())["flow"]
    assert flow["emitted"] > 0 and flow["removed"] > 0
    c = tmp_path / "chunks"  # as a farm runs it: two chunks, each with --resume
    for chunk in ("0:6", "7:14"):
        assert pbf("run", scene, "--out", c, "--frames", chunk, "--resume", "-q").exit_code == 0
    result = pbf("verify", c, "--against", a)
    assert result.exit_code == 0 and "all 15 frames identical" in result.stdout, result.stdout
    assert json.loads((c / "manifest.json").read_text())["flow"] == flow


# --------------------------------------------------------------------------- bad input
BAD = [
    ("outside the domain", dict(centre="[1.5, 0.4]"), "emitter[0].segment.centre",
     "outside the domain"),
    ("facing out of it", dict(normal="[-1.0, 0.0]"), "emitter[0].segment.centre",
     "faces out of it"),
    ("reaching outside", dict(centre="[0.5, 0.02]", normal="[1.0, 0.0]"),
     "emitter[0].segment.centre", "reaches outside the domain"),
    ("zero area", None, "emitter[0].segment.length", "zero-length"),
    ("negative speed", dict(emitter="speed = -1.0"), "emitter[0].speed", "expected a speed >= 0"),
    ("NaN speed", dict(emitter="speed = nan"), "emitter[0].speed", ""),
    ("schedule out of order", dict(emitter="speed = [[0.5, 1.0], [0.2, 1.0]]"),
     "emitter[0].speed[1]", "increase"),
    ("stop before start", dict(emitter="speed = 1.0\nstart = 0.5\nstop = 0.2"),
     "emitter[0].stop", "expected stop > start"),
    ("too fast for the CFL", dict(emitter="speed = 1000.0"), "emitter[0].speed",
     "max_substeps"),
    ("sink holding the domain", dict(extra="[[sink]]\nbox = { min = [-1.0, -1.0], "
                                           "max = [2.0, 2.0] }"),
     "sink[0].box.min", "holds the whole domain"),
    ("open floor and no inflow", None, "domain.open", "drain out"),
    ("unknown emitter key", dict(emitter="speed = 1.0\nspeeed = 2.0"), "emitter[0].speeed",
     "unknown key"),
]


@pytest.mark.parametrize("case", BAD, ids=lambda c: c[0])
def test_bad_flow_input_is_one_line_exit_2_and_writes_nothing(tmp_path, case):
    name, changes, key, fragment = case
    if name == "zero area":
        scene = _scene(tmp_path)
        scene.write_text(scene.read_text().replace("length = 0.1", "length = 0.0"))
    elif name == "open floor and no inflow":
        scene = tmp_path / "scene.toml"
        scene.write_text(TANK.format(frames=2, width=1.0, open='open = ["y-"]',
                                     fluid="[[fluid.block]]\nmin = [0.0, 0.0]\n"
                                           "max = [1.0, 0.1]",
                                     centre="[0.0, 0.4]", normal="[1.0, 0.0]",
                                     emitter="speed = 1.0", extra="")
                         .split("[[emitter]]")[0])
    else:
        scene = _scene(tmp_path, **changes)
    assert_refused(scene, key, fragment, tmp_path / "out")


def test_validate_lists_each_emitter_sink_and_the_budget(channel):
    scene, _, _ = channel
    result = pbf("validate", scene)
    assert result.exit_code == 0, result.output
    text = result.output
    assert "emitter:     nozzle: segment of 0.1 m (5 particles a layer" in text
    assert "= 0.1 m^2/s = 250 particles/s" in text
    assert "sink:        drain: box" in text and "open face:   x+" in text
    assert "budget:" in text and "MiB" in text
