"""The bundled scenes: each passes `pbf validate`, says what the issue asks of it, and runs a
couple of frames without a blow-up."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pbf_cli.commands import main
from pbf_cli.geometry.solids import obstacle_solids
from pbf_cli.io.ply import read_ply
from pbf_cli.scene.parse import load_scene

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
NAMES = ["paper_2d", "paper_3d", "dam_break_2d", "dam_break_3d", "obstacle_3d", "fill_3d",
         "dam_break_obstacle_3d", "paddle_3d", "paddle_2d", "pour_2d", "pour_3d", "channel_2d",
         "channel_3d", "float_2d", "float_3d", "drop_3d"]


def test_the_bundled_scenes_are_there():
    assert sorted(p.stem for p in CONFIGS.glob("*.toml")) == sorted(NAMES)


def _summary(stdout: str) -> dict[str, str]:
    out = {}
    for line in stdout.splitlines():
        key, _, value = line.partition(":")
        out[key.strip()] = value.strip()
    return out


EXPECTED = {  # name: (dimension, particles)
    "paper_2d": (2, 1000),
    "paper_3d": (3, 2500),
    "dam_break_2d": (2, None),
    "dam_break_3d": (3, 59_319),
    "obstacle_3d": (3, 6000),
    "fill_3d": (3, None),
    "dam_break_obstacle_3d": (3, 9750),
    "paddle_3d": (3, 6072),
    "paddle_2d": (2, 2000),
    "pour_2d": (2, 0),  # emitters only
    "pour_3d": (3, 0),
    "channel_2d": (2, 1888),
    "channel_3d": (3, 3516),
    "float_2d": (2, None),
    "float_3d": (3, None),
    "drop_3d": (3, None),
}


@pytest.mark.parametrize("name", NAMES)
def test_validate_passes_and_summarises(name):
    path = CONFIGS / f"{name}.toml"
    result = CliRunner().invoke(main, ["validate", str(path)])
    assert result.exit_code == 0, result.output
    s = _summary(result.stdout)
    dim, particles = EXPECTED[name]
    assert s["dimension"] == str(dim)
    if particles is not None:
        assert s["particles"].split()[0] == str(particles)
    for key in ("spacing", "kernel", "mass", "domain", "frames", "substeps", "terms", "memory"):
        assert s.get(key), f"the summary lacks {key}: {result.stdout}"
    assert "Traceback" not in result.output


@pytest.mark.parametrize("name", NAMES)
def test_bundled_scenes_raise_no_compression_warning(name):
    """The bundled scenes use settings that settle: validate has nothing to warn about."""
    result = CliRunner().invoke(main, ["validate", str(CONFIGS / f"{name}.toml")])
    assert result.exit_code == 0
    assert "warning" not in result.stderr, result.stderr


def test_paper_scenes_have_their_pushers():
    p2, p3 = load_scene(CONFIGS / "paper_2d.toml"), load_scene(CONFIGS / "paper_3d.toml")
    for sc in (p2, p3):
        assert sc.pusher is not None and sc.pusher.repeat
        coords = [c for _, c in sc.pusher.keyframes]
        assert max(coords) - min(coords) > 0.1  # it moves back and forth
        assert coords[0] == coords[-1]


def test_dam_break_3d_matches_splishsplash_dambreakmodel():
    sc = load_scene(CONFIGS / "dam_break_3d.toml")
    assert sc.domain.min == (-2.0, 0.0, -0.75) and sc.domain.max == (2.0, 3.0, 0.75)
    (block,) = sc.fluid.blocks
    assert block.min == (-1.95, 0.05, -0.5) and block.max == (-0.95, 1.05, 0.5)
    assert sc.solver.iterations == 5
    assert 1.0 / (sc.scene.fps * sc.solver.substeps) == pytest.approx(0.002)
    from pbf_cli.geometry.seeding import plan_layout

    layout = plan_layout(sc)
    assert layout.particles == 39**3 and layout.lattice == ((39, 39, 39),)
    assert layout.spacing == pytest.approx(0.025, rel=0.05)
    assert sc.solver.kernel_ratio * layout.spacing == pytest.approx(0.05, rel=0.05)


def test_dam_break_2d_is_a_column_in_a_tank():
    sc = load_scene(CONFIGS / "dam_break_2d.toml")
    (block,) = sc.fluid.blocks
    assert sc.dim == 2 and sc.pusher is None
    assert block.size[1] > block.size[0]  # a column
    assert sc.domain.size[0] > 3 * block.size[0]  # room to run


@pytest.mark.parametrize("name", NAMES)
def test_bundled_scene_runs_two_frames(tmp_path, name):
    out = tmp_path / "frames"
    result = CliRunner().invoke(main, ["run", str(CONFIGS / f"{name}.toml"), "--out", str(out),
                                       "--frames", "2", "--quiet"])
    assert result.exit_code == 0, result.output
    sc = load_scene(CONFIGS / f"{name}.toml")
    names = sorted(p.name for p in out.iterdir() if p.name != "checkpoint")
    assert names == sorted(["frame_0000.ply", "frame_0001.ply", "frame_0002.ply", "manifest.json"] +
        (["obstacles"] if sc.obstacles else []) + (["bodies", "bodies.csv"] if sc.bodies else []))
    manifest = json.loads((out / "manifest.json").read_text())
    lo, hi = np.array(sc.domain.min), np.array(sc.domain.max)
    for entry in manifest["frames"]:
        assert math.isfinite(entry["mean_density_ratio"])
        if not sc.emitters:  # a first layer or two in the air is under-dense
            assert 0.5 < entry["mean_density_ratio"] < 1.1
        assert entry["max_density_ratio"] < 1.3
    frame = read_ply(out / "frame_0002.ply")
    pos = np.column_stack([frame["x"], frame["y"], frame["z"]])[:, :sc.dim]
    assert len(pos) == (manifest["frames"][-1]["particles"] if sc.has_flow
                        else manifest["particles"])
    assert np.isfinite(pos).all() and (pos >= lo - 1e-6).all() and (pos <= hi + 1e-6).all()
    for o, solid in zip(sc.obstacles, obstacle_solids(sc)):  # nobody inside an obstacle
        r, shift = o.pose(manifest["frames"][-1]["time"])  # where it is then: R x0 + T
        assert not solid.inside((pos - shift) @ np.asarray(r)).any()


def test_obstacle_scenes_are_what_the_issue_asks():
    kleefsman = load_scene(CONFIGS / "dam_break_obstacle_3d.toml")
    assert kleefsman.domain.max == (3.22, 1.0, 1.0)
    (column,) = kleefsman.fluid.blocks
    assert (column.min, column.max) == ((1.992, 0.0, 0.0), (3.22, 0.55, 1.0))
    (box,) = kleefsman.obstacles
    assert box.shape.box_min == (0.6635, 0.0, 0.2985) and box.shape.box_max == (0.8245, 0.161,
                                                                                  0.7015)
    rock = load_scene(CONFIGS / "obstacle_3d.toml")
    assert rock.obstacles[0].shape.kind == "mesh"
    assert (CONFIGS / rock.obstacles[0].shape.mesh).stat().st_size < 100_000  # kept small
    fill = load_scene(CONFIGS / "fill_3d.toml")
    assert fill.fluid.blocks[0].shape.kind == "mesh"
    (wheel,) = load_scene(CONFIGS / "paddle_3d.toml").obstacles  # a paddle wheel that turns
    assert wheel.shape.kind == "mesh" and wheel.turning and wheel.angular_velocity[2] != 0.0
