"""The scene schema (TOML -> frozen dataclasses), exact particle counts, the pusher schedule."""

import dataclasses
import math

import numpy as np
import pytest

from pbf_cli.errors import SceneError
from pbf_cli.geometry.motion import extent, wall_position
from pbf_cli.geometry.seeding import plan_layout, seed_positions
from pbf_cli.scene.parse import load_scene, parse_scene

from tiny_scenes import TINY_2D, TINY_3D, del_key, scene, to_toml

ISSUE_EXAMPLE = """
[scene]
name = "dam_break_3d"
dimension = 3
frames = 120
fps = 30
seed = 0

[domain]
min = [0.0, 0.0, 0.0]
max = [1.6, 0.8, 0.6]

[fluid]
particles = 2500
rest_density = 1000.0

[[fluid.block]]
min = [0.0, 0.0, 0.0]
max = [0.4, 0.8, 0.6]
velocity = [0.0, 0.0, 0.0]

[solver]
substeps = 4
iterations = 4
gravity = [0.0, -9.81, 0.0]
[solver.tensile]
k = 0.1
n = 4
dq = 0.2
[solver.viscosity]
c = 0.01
[solver.vorticity]
epsilon = 0.0002

[pusher]
wall = "x+"
keyframes = [[0.0, 1.6], [1.0, 1.1], [2.0, 1.6]]
repeat = true

[output]
attributes = ["velocity", "density"]
"""


def test_issue_example_loads_with_every_key():
    sc = parse_scene(ISSUE_EXAMPLE, "example.toml")
    assert sc.dim == 3 and sc.scene.name == "dam_break_3d" and sc.scene.frames == 120
    assert sc.scene.fps == 30.0 and sc.scene.seed == 0
    assert sc.domain.min == (0.0, 0.0, 0.0) and sc.domain.max == (1.6, 0.8, 0.6)
    assert sc.fluid.particles == 2500 and sc.fluid.spacing is None
    assert sc.fluid.rest_density == 1000.0
    assert len(sc.fluid.blocks) == 1 and sc.fluid.blocks[0].max == (0.4, 0.8, 0.6)
    assert sc.solver.substeps == 4 and sc.solver.iterations == 4
    assert sc.solver.gravity == (0.0, -9.81, 0.0)
    assert (sc.solver.tensile.k, sc.solver.tensile.n, sc.solver.tensile.dq) == (0.1, 4, 0.2)
    assert sc.solver.viscosity.c == 0.01 and sc.solver.vorticity.epsilon == 0.0002
    assert sc.pusher.wall == "x+" and sc.pusher.repeat is True
    assert sc.pusher.keyframes == ((0.0, 1.6), (1.0, 1.1), (2.0, 1.6))
    assert sc.output.attributes == ("velocity", "density")
    assert sc.source == "example.toml"


def test_defaults_are_resolved_and_optional_terms_absent():
    sc = parse_scene("""
        [scene]
        dimension = 2
        [domain]
        min = [0.0, 0.0]
        max = [1.0, 1.0]
        [fluid]
        spacing = 0.05
        [[fluid.block]]
        min = [0.0, 0.0]
        max = [0.5, 0.5]
    """.replace("\n        ", "\n"))
    assert sc.solver.gravity == (0.0, -9.81)  # down along y, in the scene's own dimension
    assert sc.fluid.blocks[0].velocity == (0.0, 0.0)
    assert sc.solver.tensile is None and sc.solver.viscosity is None
    assert sc.solver.vorticity is None and sc.pusher is None
    assert sc.solver.kernel_ratio > 1 and sc.solver.relaxation > 0
    d = sc.to_dict()
    assert d["solver"]["substeps"] == 4 and d["fluid"]["rest_density"] == 1000.0
    assert d["output"]["attributes"] == ("velocity", "density")
    assert "source" not in d


def test_scene_is_frozen_and_with_frames_keeps_the_hash():
    sc = parse_scene(to_toml(TINY_3D))
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.solver.substeps = 2
    longer = sc.with_frames(50)
    assert longer.scene.frames == 50 and sc.scene.frames == 3
    assert longer.physics_hash() == sc.physics_hash()
    other = parse_scene(to_toml(scene(TINY_3D, **{"solver.substeps": 9})))
    assert other.physics_hash() != sc.physics_hash()
    assert len(sc.physics_hash()) == 64


def test_load_scene_reads_a_file(write_scene):
    p = write_scene(to_toml(TINY_2D))
    sc = load_scene(p)
    assert sc.source == str(p) and sc == parse_scene(to_toml(TINY_2D))


def test_scene_error_is_one_line_with_file_and_key():
    with pytest.raises(SceneError) as e:
        parse_scene(to_toml(scene(TINY_2D, **{"solver.substeps": 0})), "tank.toml")
    assert e.value.source == "tank.toml" and e.value.key == "solver.substeps"
    assert str(e.value).startswith("tank.toml: solver.substeps: expected")
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("dim", [2, 3])
def test_oscillating_pusher_defaults_to_an_inset_rest(dim):
    base = TINY_2D if dim == 2 else TINY_3D
    d = scene(base)
    del_key(d, "pusher.keyframes")
    d["pusher"]["oscillate"] = {"amplitude": 0.05, "period": 2.0}
    sc = parse_scene(to_toml(d))
    hi = sc.domain.max[0]
    assert sc.pusher.oscillate.rest == pytest.approx(hi - 0.05)
    assert extent(sc.pusher) == pytest.approx((hi - 0.1, hi))
    assert wall_position(sc.pusher, 0.5) == pytest.approx(hi)  # a quarter period: the wall


# --------------------------------------------------------------------------- particle counts


def _count_scene(particles, blocks, dim=3):
    domain = [4.0] * dim
    return parse_scene(to_toml({
        "scene": {"dimension": dim},
        "domain": {"min": [0.0] * dim, "max": domain},
        "fluid": {"particles": particles, "block": [{"min": a, "max": b} for a, b in blocks]},
    }))


BLOCKS_3D = [([0.0, 0.0, 0.0], [1.0, 0.7, 0.9]), ([2.0, 0.0, 2.0], [3.5, 0.3, 2.4]),
             ([0.0, 2.0, 0.0], [0.25, 3.0, 0.33])]


@pytest.mark.parametrize("particles", [1, 7, 1000, 2500, 12_345])
def test_particle_count_is_exact_and_shared_by_volume(particles):
    sc = _count_scene(particles, BLOCKS_3D)
    layout = plan_layout(sc)
    assert layout.particles == particles
    volumes = np.array([b.volume for b in sc.fluid.blocks])
    exact = particles * volumes / volumes.sum()
    assert np.all(np.abs(np.array(layout.counts) - exact) < 1.0)  # largest remainder
    for n, count in zip(layout.lattice, layout.counts):
        assert math.prod(n) >= count  # every block's lattice holds its share
    pos, vel = seed_positions(sc, layout)
    assert pos.shape == (particles, 3) and vel.shape == (particles, 3)
    start = 0
    for b, count in zip(sc.fluid.blocks, layout.counts):
        p = pos[start:start + count]
        assert (p >= np.array(b.min)).all() and (p <= np.array(b.max)).all()
        start += count
    assert len(np.unique(pos.round(9), axis=0)) == particles


def test_cube_count_and_spacing_of_the_benchmark_block():
    """39^3 particles in a 1 m cube sit on a lattice of spacing 1/39 m."""
    sc = _count_scene(39**3, [([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])])
    layout = plan_layout(sc)
    assert layout.particles == 59_319 and layout.lattice == ((39, 39, 39),)
    assert layout.spacing == pytest.approx(1.0 / 39.0, rel=1e-6)


def test_surplus_is_dropped_from_the_top():
    """10 particles in a lattice that holds more: the points dropped are all from the top layer."""
    sc = _count_scene(10, [([0.0, 0.0, 0.0], [1.0, 1.5, 1.0])])
    layout = plan_layout(sc)
    pos, _ = seed_positions(sc, layout)
    assert layout.particles == 10 and math.prod(layout.lattice[0]) > 10
    ys = np.unique(pos[:, 1].round(9))
    full = [np.count_nonzero(np.isclose(pos[:, 1], y)) for y in ys]
    assert full[:-1] == [full[0]] * (len(full) - 1)  # every layer below the top is complete
    assert full[-1] < full[0]


def test_spacing_mode_fills_the_block_and_lattice_starts_half_a_spacing_in():
    sc = parse_scene(to_toml(TINY_2D))
    layout = plan_layout(sc)
    assert layout.particles == 200 and layout.lattice == ((20, 10),)
    pos, _ = seed_positions(sc, layout)
    assert pos[:, 0].min() == pytest.approx(0.01) and pos[:, 1].min() == pytest.approx(0.01)
    assert pos[:, 0].max() == pytest.approx(0.39) and pos[:, 1].max() == pytest.approx(0.19)


def test_seeding_is_deterministic_and_jitter_is_seeded():
    d = scene(TINY_2D, **{"fluid.jitter": 0.1})
    sc = parse_scene(to_toml(d))
    a, _ = seed_positions(sc, plan_layout(sc))
    b, _ = seed_positions(sc, plan_layout(sc))
    assert np.array_equal(a, b)
    other = parse_scene(to_toml(scene(d, **{"scene.seed": 1})))
    c, _ = seed_positions(other, plan_layout(other))
    assert not np.array_equal(a, c)
    plain = parse_scene(to_toml(TINY_2D))
    p, _ = seed_positions(plain, plan_layout(plain))
    assert 0 < np.abs(a - p).max() <= 0.1 * 0.02 + 1e-12


def test_block_velocity_is_the_initial_velocity():
    sc = parse_scene(to_toml(scene(TINY_3D, **{"fluid.block[0].velocity": [1.0, -2.0, 0.5]})))
    _, vel = seed_positions(sc, plan_layout(sc))
    assert (vel == np.array([1.0, -2.0, 0.5])).all()


# --------------------------------------------------------------------------- pusher schedule


def test_keyframes_interpolate_linearly_and_repeat():
    sc = parse_scene(ISSUE_EXAMPLE)
    p = sc.pusher
    assert wall_position(p, 0.0) == pytest.approx(1.6)
    assert wall_position(p, 0.5) == pytest.approx(1.35)
    assert wall_position(p, 1.0) == pytest.approx(1.1)
    assert wall_position(p, 1.5) == pytest.approx(1.35)
    assert wall_position(p, 2.5) == pytest.approx(1.35)  # looped
    assert wall_position(p, 3.0) == pytest.approx(1.1)
    once = dataclasses.replace(p, repeat=False)
    assert wall_position(once, 3.0) == pytest.approx(1.6)  # holds the last keyframe
    assert extent(p) == (1.1, 1.6)


def test_an_unknown_key_names_the_keys_that_table_knows():
    text = ("[scene]\ndimension = 2\n[domain]\nmin = [0, 0]\nmax = [1, 1]\n[fluid]\n"
            "spacing = 0.1\n[[fluid.block]]\nmin = [0, 0]\nmax = [0.5, 0.5]\n"
            "[solver]\nsubstep = 4\n")
    with pytest.raises(SceneError) as e:
        parse_scene(text, "s.toml")
    assert e.value.key == "solver.substep"
    assert "substeps" in e.value.message and "iterations" in e.value.message


def test_a_misspelt_table_is_unknown_not_missing():
    with pytest.raises(SceneError) as e:
        parse_scene("[scene]\ndimension = 2\n[domian]\nmin = [0, 0]\n", "s.toml")
    assert e.value.key == "domian"
    assert "unknown key" in e.value.message and "domain" in e.value.message
