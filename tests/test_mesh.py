"""Filling closed surface meshes (STL ascii/binary, OBJ) with lattice particles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from sphflow.mesh import fill_mesh, inside_mesh, load_mesh


def _export(mesh, path: Path, **kw) -> Path:
    mesh.export(str(path), **kw)
    return path


def _lattice(lo, n, dx) -> np.ndarray:
    axes = [lo[i] + (np.arange(n[i]) + 0.5) * dx for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


@pytest.mark.parametrize("fmt", ["stl", "stl_ascii", "obj"])
def test_sphere_volume_and_analytic_sites(tmp_path, fmt):
    dx, radius = 0.1, 1.0
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    path = _export(sphere, tmp_path / f"sphere.{fmt.split('_')[0]}",
                   **({"file_type": "stl_ascii"} if fmt == "stl_ascii" else {}))
    if fmt == "stl_ascii":
        assert path.read_bytes().startswith(b"solid")
    pos = fill_mesh(path, dx)
    assert pos.shape[1] == 3
    assert abs(len(pos) * dx**3 - sphere.volume) / sphere.volume < 0.03
    # compared with the true sphere on the same lattice: the icosphere lies inside it,
    # within its inradius everything is kept and outside the sphere nothing is
    lo = sphere.vertices.min(axis=0)
    grid = _lattice(lo, np.ceil((sphere.vertices.max(axis=0) - lo) / dx).astype(int), dx)
    r = np.linalg.norm(grid, axis=1)
    r_pos = np.linalg.norm(pos, axis=1)
    assert r_pos.max() < radius
    inradius = np.abs((sphere.face_normals * sphere.triangles_center).sum(axis=1)).min()
    assert np.count_nonzero(r < inradius) <= len(pos) <= np.count_nonzero(r < radius)


def test_box_fill_equals_box_lattice(tmp_path):
    dx = 0.05
    ext = np.array([6, 4, 10]) * dx
    box = trimesh.creation.box(extents=ext)
    pos = fill_mesh(_export(box, tmp_path / "box.stl"), dx, origin=(0.0, 0.0, 0.0))
    expected = _lattice(np.zeros(3), [6, 4, 10], dx)
    assert len(pos) == 6 * 4 * 10
    np.testing.assert_allclose(np.sort(pos.view("f8,f8,f8"), axis=0).view("f8").reshape(-1, 3),
                               np.sort(expected.view("f8,f8,f8"), axis=0).view("f8").reshape(-1, 3), atol=1e-12)


def test_scale_and_origin(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    path = _export(box, tmp_path / "box.obj")
    pos = fill_mesh(path, 0.5, origin=(10.0, -5.0, 1.0), scale=2.0)
    assert len(pos) == 4 * 8 * 12
    np.testing.assert_allclose(pos.min(axis=0), [10.25, -4.75, 1.25])
    np.testing.assert_allclose(pos.max(axis=0), [11.75, -1.25, 6.75])
    same = fill_mesh(path, 0.5)  # default origin keeps file coordinates (box centred on 0)
    np.testing.assert_allclose(same.min(axis=0), [-0.25, -0.75, -1.25])


def test_torus_hole_is_empty(tmp_path):
    dx = 0.1
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=64, minor_sections=32)
    assert torus.is_watertight
    pos = fill_mesh(_export(torus, tmp_path / "torus.stl"), dx)
    rho = np.hypot(pos[:, 0], pos[:, 1])
    assert rho.min() > 0.6 - dx  # no site in the hole, near the axis in particular
    assert not np.any(rho < 0.5)
    assert abs(len(pos) * dx**3 - torus.volume) / torus.volume < 0.05


def test_rays_through_vertices_edges_and_surface_points_count_once():
    # box [0, 4]^3 probed on the integer grid: every column with x or y in {0, 4} runs
    # along a face, edge or vertex; the half-open rule makes the inside [0, 4)^3 exactly
    box = trimesh.creation.box(extents=(4.0, 4.0, 4.0))
    v = box.vertices + 2.0
    g = np.stack(np.meshgrid(*[np.arange(-1.0, 6.0)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    got = inside_mesh(g, v, box.faces)
    np.testing.assert_array_equal(got, np.all((g >= 0) & (g < 4), axis=1))
    # octahedron: the z axis runs through both apex vertices, where four faces meet
    verts = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    faces = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    pts = np.array([[0, 0, z] for z in (-1.5, -0.5, 0.0, 0.5, 1.5)]
                   + [[x, 0, -3.0] for x in (-0.5, 0.5)] + [[0, y, -3.0] for y in (-0.5, 0.5)]
                   + [[0.25, 0.25, 0.0], [0.6, 0.6, 0.0]]
                   # on the equator edges: displaced by (eps, eps^2, eps^3) out of / into the solid
                   + [[0.5, 0.5, 0.0], [-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [-0.5, 0.5, 0.0]], float)
    np.testing.assert_array_equal(inside_mesh(pts, verts, faces),
                                  [False, True, True, True, False] + [False] * 4 + [True, False]
                                  + [False, True, False, True])


def test_fill_box_whose_corners_sit_on_lattice_columns(tmp_path):
    # two boxes in one closed mesh: A fixes the lattice (faces halfway between sites),
    # B has its faces through lattice sites, so rays run along its edges and vertices.
    # dx a power of two keeps every coordinate exact in binary STL's float32.
    dx = 0.5
    a = trimesh.creation.box(bounds=[[0, 0, 0], [4 * dx, 4 * dx, 4 * dx]])
    b = trimesh.creation.box(bounds=[[6.5 * dx, 6.5 * dx, 0.5 * dx], [9.5 * dx, 9.5 * dx, 3.5 * dx]])
    mesh = trimesh.util.concatenate([a, b])
    assert mesh.is_watertight
    pos = fill_mesh(_export(mesh, tmp_path / "two_boxes.stl"), dx)
    in_b = pos[:, 0] > 5 * dx
    assert np.count_nonzero(~in_b) == 64
    assert np.count_nonzero(in_b) == 27  # [6.5, 9.5) x [6.5, 9.5) x [0.5, 3.5) in units of dx
    np.testing.assert_allclose(pos[in_b].min(axis=0), [6.5 * dx, 6.5 * dx, 0.5 * dx])
    np.testing.assert_allclose(pos[in_b].max(axis=0), [8.5 * dx, 8.5 * dx, 2.5 * dx])


def test_inside_mesh_random_points_in_sphere():
    radius = 1.0
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    pts = np.random.default_rng(3).uniform(-1.2, 1.2, size=(30_000, 3))
    got = inside_mesh(pts, sphere.vertices, sphere.faces)
    r = np.linalg.norm(pts, axis=1)
    wrong = got != (r < radius)
    assert np.all(np.abs(r[wrong] - radius) < 0.01 * radius)
    assert got.sum() > 0.9 * np.count_nonzero(r < radius)


def test_load_mesh_returns_arrays(tmp_path):
    v, t = load_mesh(_export(trimesh.creation.box(), tmp_path / "b.obj"))
    assert v.dtype == np.float64 and v.shape == (8, 3)
    assert t.dtype == np.int64 and t.shape == (12, 3)


def test_open_mesh_is_refused(tmp_path):
    box = trimesh.creation.box()
    box.update_faces(np.arange(len(box.faces)) >= 2)  # drop one face (two triangles)
    path = _export(box, tmp_path / "open.stl")
    with pytest.raises(ValueError, match="closed|watertight") as err:
        fill_mesh(path, 0.1)
    assert "open.stl" in str(err.value)


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match=r"\.stl, \.obj") as err:
        load_mesh(tmp_path / "shape.ply")
    assert "shape.ply" in str(err.value)
    with pytest.raises(ValueError, match="does not exist") as err:
        load_mesh(tmp_path / "missing.stl")
    assert "missing.stl" in str(err.value)
    junk = tmp_path / "junk.stl"
    junk.write_text("this is not a mesh\n")
    with pytest.raises(ValueError, match="junk.stl"):
        load_mesh(junk)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(ValueError, match="empty.obj"):
        load_mesh(empty)


def test_mesh_smaller_than_dx_and_bad_arguments(tmp_path):
    path = _export(trimesh.creation.icosphere(subdivisions=1, radius=0.01), tmp_path / "tiny.stl")
    with pytest.raises(ValueError, match="no lattice site"):
        fill_mesh(path, 1.0)
    with pytest.raises(ValueError, match="3D"):
        fill_mesh(path, 0.001, dim=2)
    with pytest.raises(ValueError, match="dx"):
        fill_mesh(path, 0.0)
