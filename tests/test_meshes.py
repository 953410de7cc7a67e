"""Tests for hvfc_viewer.rig.meshes (Panda visual meshes from example-robot-data)."""

from __future__ import annotations

import importlib.metadata
import pathlib
import site
import sys

import numpy as np
import pytest

from hvfc_viewer.rig import meshes
from hvfc_viewer.rig.meshes import (
    MESH_STEMS,
    VisualMesh,
    load_visual_meshes,
    panda_description_dir,
)

STEMS = ["link0", "link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand", "finger"]


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    return tmp_path_factory.mktemp("mesh_cache")


@pytest.fixture(scope="module")
def full(cache_dir: pathlib.Path) -> dict[str, list[VisualMesh]]:
    return load_visual_meshes(1.0, cache_dir=cache_dir)


@pytest.fixture(scope="module")
def light(cache_dir: pathlib.Path) -> dict[str, list[VisualMesh]]:
    return load_visual_meshes(0.10, cache_dir=cache_dir)


def _all(result: dict[str, list[VisualMesh]]) -> list[VisualMesh]:
    return [m for stem in STEMS for m in result[stem]]


def _triangles(result: dict[str, list[VisualMesh]]) -> int:
    return sum(len(m.faces) for m in _all(result))


def test_description_dir_has_all_files() -> None:
    visual = panda_description_dir() / "meshes" / "visual"
    for stem in STEMS:
        assert (visual / f"{stem}.dae").is_file()


class _Located:
    """A distribution's metadata found in `folder` (importlib.metadata's locate_file)."""

    def __init__(self, folder: pathlib.Path) -> None:
        self.folder = folder

    def locate_file(self, name: str) -> pathlib.Path:
        return self.folder / name


def _no_distribution(name: str):
    raise importlib.metadata.PackageNotFoundError(name)


def test_description_dir_is_found_where_its_metadata_is(monkeypatch, tmp_path) -> None:
    """example-robot-data in a folder that is no site folder (PYTHONPATH, --target)."""
    found = tmp_path / "elsewhere" / "cmeel.prefix" / "share" / "example-robot-data" / \
        "robots" / "panda_description"
    (found / "urdf").mkdir(parents=True)
    (found / "urdf" / "panda.urdf").write_text("<robot name='panda'/>")
    monkeypatch.setattr(importlib.metadata, "distribution",
                        lambda name: _Located(tmp_path / "elsewhere"))
    monkeypatch.setattr(site, "getsitepackages", lambda: [str(tmp_path / "sp")])
    assert panda_description_dir() == found


def test_description_dir_not_found_names_search(monkeypatch, tmp_path: pathlib.Path) -> None:
    monkeypatch.setattr(importlib.metadata, "distribution", _no_distribution)
    monkeypatch.setattr(site, "getsitepackages", lambda: [str(tmp_path / "sp")])
    monkeypatch.setattr(site, "ENABLE_USER_SITE", False)
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "prefix"))
    monkeypatch.setattr(sys, "base_prefix", str(tmp_path / "prefix"))
    with pytest.raises(FileNotFoundError) as err:
        panda_description_dir()
    assert str(tmp_path / "sp" / "cmeel.prefix") in str(err.value)
    assert "example-robot-data" in str(err.value)


def test_all_files_load(full, light) -> None:
    assert list(MESH_STEMS) == STEMS
    for result in (full, light):
        assert list(result) == STEMS
        assert all(len(result[stem]) >= 1 for stem in STEMS)
        names = [m.name for m in _all(result)]
        assert len(set(names)) == len(names)
    # one sub-mesh per material, same split at every level (57 in the 6.0.0 wheel)
    assert [m.name for m in _all(full)] == [m.name for m in _all(light)]
    assert 50 <= len(_all(full)) <= 65
    assert full["link3"][2].name == "link3_2"


def test_triangle_counts(full, light) -> None:
    assert 120_000 <= _triangles(full) <= 150_000
    assert 8_000 <= _triangles(light) <= 25_000


def test_min_faces_kept(full, light) -> None:
    for orig, small in zip(_all(full), _all(light), strict=True):
        assert len(small.faces) >= min(200, len(orig.faces)), small.name
        assert len(small.faces) <= len(orig.faces), small.name


@pytest.mark.parametrize("level", ["full", "light"])
def test_meshes_are_valid(level: str, request: pytest.FixtureRequest) -> None:
    for m in _all(request.getfixturevalue(level)):
        assert m.vertices.dtype == np.float64 and m.vertices.ndim == 2 and m.vertices.shape[1] == 3
        assert m.faces.dtype == np.int32 and m.faces.ndim == 2 and m.faces.shape[1] == 3
        assert len(m.faces) > 0
        assert np.isfinite(m.vertices).all()
        assert m.faces.min() >= 0 and m.faces.max() < len(m.vertices)
        assert len(m.vertices) >= 4
        # not coplanar: a nonzero extent along the least principal axis
        centred = m.vertices - m.vertices.mean(axis=0)
        assert np.linalg.svd(centred, compute_uv=False)[-1] > 0, m.name
        assert np.abs(m.vertices).max() < 0.5  # metres, in the link frame


@pytest.mark.parametrize("level", ["full", "light"])
def test_link0_bounding_box(level: str, request: pytest.FixtureRequest) -> None:
    v = np.concatenate([m.vertices for m in request.getfixturevalue(level)["link0"]])
    lo, hi = v.min(axis=0), v.max(axis=0)
    # measured at full quality: x -0.154..0.072, y -0.095..0.095, z 0.0..0.140
    np.testing.assert_allclose(lo, [-0.154, -0.095, 0.0], atol=0.005)
    np.testing.assert_allclose(hi, [0.072, 0.095, 0.140], atol=0.005)


def test_colours(full) -> None:
    rgbas = np.array([m.rgba for m in _all(full)])
    assert rgbas.shape[1] == 4
    assert ((rgbas >= 0.0) & (rgbas <= 1.0)).all()
    brightness = rgbas[:, :3].mean(axis=1)
    assert (brightness > 0.7).any()  # white shells
    assert (brightness < 0.3).any()  # dark grey joints rings
    assert all(isinstance(c, float) for c in full["link0"][0].rgba)


def test_second_call_hits_cache(light, cache_dir: pathlib.Path, monkeypatch) -> None:
    assert len(list(cache_dir.glob("*.npz"))) == 2  # one per (fraction, min_faces, version)
    assert not list(cache_dir.glob("*.tmp"))

    def no_build(*args, **kwargs):
        raise AssertionError("cache miss: meshes were rebuilt")

    monkeypatch.setattr(meshes, "_load_file", no_build)
    again = load_visual_meshes(0.10, cache_dir=cache_dir)
    assert list(again) == STEMS
    for a, b in zip(_all(light), _all(again), strict=True):
        assert a.name == b.name
        assert a.rgba == b.rgba
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)
        assert b.vertices.dtype == np.float64 and b.faces.dtype == np.int32


def _fake_load_file(path, stem, fraction, min_faces):
    tetra = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], dtype=np.float64)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int32)
    return [VisualMesh(f"{stem}_0", tetra, faces, (1.0, 1.0, 1.0, 1.0))]


def test_corrupt_cache_is_rebuilt(tmp_path: pathlib.Path, monkeypatch) -> None:
    monkeypatch.setattr(meshes, "_load_file", _fake_load_file)
    first = load_visual_meshes(0.5, cache_dir=tmp_path)
    (cache_file,) = tmp_path.glob("*.npz")
    cache_file.write_bytes(b"not a zip file")
    with pytest.warns(UserWarning, match="rebuilding"):
        rebuilt = load_visual_meshes(0.5, cache_dir=tmp_path)
    np.testing.assert_array_equal(rebuilt["hand"][0].vertices, first["hand"][0].vertices)
    # the rewritten file is valid again: no warning, no rebuild
    monkeypatch.setattr(meshes, "_load_file", lambda *a: pytest.fail("rebuilt a good cache"))
    assert list(load_visual_meshes(0.5, cache_dir=tmp_path)) == STEMS
    assert sorted(p.name for p in tmp_path.iterdir()) == [cache_file.name]


def test_default_cache_dir_from_env(tmp_path: pathlib.Path, monkeypatch) -> None:
    monkeypatch.setattr(meshes, "_load_file", _fake_load_file)
    monkeypatch.setenv("HVFC_CACHE_DIR", str(tmp_path / "env_cache"))
    load_visual_meshes(0.25, min_faces=50)
    names = [p.name for p in (tmp_path / "env_cache").glob("*.npz")]
    assert len(names) == 1 and "0.25" in names[0] and "50" in names[0]


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, float("nan"), "0.1", None])
def test_bad_fraction(bad, tmp_path: pathlib.Path) -> None:
    with pytest.raises(ValueError, match="fraction"):
        load_visual_meshes(bad, cache_dir=tmp_path)


def test_mujoco_accepts_meshes(light) -> None:
    mujoco = pytest.importorskip("mujoco")
    spec = mujoco.MjSpec()
    for m in _all(light):
        body = spec.worldbody.add_body(name=f"b_{m.name}")
        body.add_freejoint()  # moving body: MuJoCo computes mass/inertia from the mesh
        mesh = spec.add_mesh(name=m.name)
        mesh.uservert = m.vertices.ravel().tolist()
        mesh.userface = m.faces.ravel().tolist()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=m.name, rgba=list(m.rgba))
    model = spec.compile()
    assert model.nmesh == len(_all(light))
    assert model.nmeshface == _triangles(light)
