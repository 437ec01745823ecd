"""`pbf scenes`: a bundled scene printed or copied must run from any folder, meshes included."""

from __future__ import annotations

from batch_helpers import pbf


def test_a_printed_scene_refers_to_its_meshes_by_absolute_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = pbf("scenes", "fill_3d")
    assert r.exit_code == 0
    mesh_lines = [line for line in r.stdout.splitlines() if line.startswith("mesh =")]
    assert mesh_lines and all('"/' in line and 'torus.ply"' in line for line in mesh_lines)
    (tmp_path / "my.toml").write_text(r.stdout)
    assert pbf("validate", "my.toml").exit_code == 0  # from a folder with no meshes/ beside it


def test_copy_writes_the_scene_and_its_meshes_and_never_overwrites(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = pbf("scenes", "obstacle_3d", "--copy", "shot")
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "shot" / "obstacle_3d.toml").is_file()
    assert (tmp_path / "shot" / "meshes" / "rock.ply").is_file()
    assert 'mesh = "meshes/rock.ply"' in (tmp_path / "shot" / "obstacle_3d.toml").read_text()
    assert pbf("validate", "shot/obstacle_3d.toml").exit_code == 0
    (tmp_path / "shot" / "obstacle_3d.toml").write_text("# mine\n")
    r = pbf("scenes", "obstacle_3d", "--copy", "shot")
    assert r.exit_code == 2 and "exists" in r.stderr
    assert (tmp_path / "shot" / "obstacle_3d.toml").read_text() == "# mine\n"


def test_copy_without_a_name_and_an_unknown_name_are_bad_input(tmp_path):
    assert pbf("scenes", "--copy", tmp_path / "x").exit_code == 2
    r = pbf("scenes", "no_such_scene")
    assert r.exit_code == 2 and "not a bundled scene" in r.stderr
    assert not (tmp_path / "x").exists()
