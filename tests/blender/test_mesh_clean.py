"""convert.clean_mesh on open meshes: small holes capped into a solid, large openings kept as a shell.
Independent checks: trimesh's watertightness and volume against the closed form of the sphere the
mesh was cut from."""

import numpy as np
import pytest
import trimesh

bpy = pytest.importorskip("bpy")

from icap_addon import convert  # noqa: E402
from solver.errors import IcapError  # noqa: E402


def _holed_sphere(cut_z, r=0.03):
    """An icosphere of radius r with the triangles whose centres lie above z = cut_z removed."""
    s = trimesh.creation.icosphere(subdivisions=3, radius=r)
    return s.vertices, s.faces[s.triangles_center[:, 2] < cut_z]


def test_a_sphere_with_a_small_hole_is_closed_into_a_solid():
    r = 0.03
    V, F = _holed_sphere(0.97 * r, r)
    assert len(F) < 1280  # the cut made a hole
    V2, F2, issues = convert.clean_mesh(V, F, "Ball")
    m = trimesh.Trimesh(V2, F2, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(4 / 3 * np.pi * r**3, rel=0.02)  # positive: outward normals
    assert any("'Ball' has 1 small hole(s)" in i and "a solid" in i for i in issues), issues


def test_a_bowl_stays_an_open_surface_shell():
    V, F = _holed_sphere(0.0)  # half the sphere: its opening adds a third to its area
    V2, F2, issues = convert.clean_mesh(V, F, "Bowl")
    assert any("'Bowl' is an open surface" in i for i in issues), issues
    shell = trimesh.Trimesh(V2, F2, process=False)
    assert shell.volume == pytest.approx(2 * np.pi * 0.03**2 * convert.SHELL_THICKNESS, rel=0.06)  # area × thickness


def test_suzanne_is_a_solid_with_her_eyes_and_sockets_capped(empty_scene):
    bpy.ops.mesh.primitive_monkey_add(size=0.08)
    me = bpy.context.active_object.data
    V = np.array([v.co for v in me.vertices])
    F = np.array(
        [(p.vertices[0], p.vertices[k], p.vertices[k + 1]) for p in me.polygons for k in range(1, len(p.vertices) - 1)]
    )
    V2, F2, issues = convert.clean_mesh(V, F, "Suzanne")
    m = trimesh.Trimesh(V2, F2, process=False)
    assert m.is_watertight and m.volume > 0
    assert any("'Suzanne' has 4 small hole(s)" in i for i in issues), issues


def test_a_vertex_that_is_not_finite_is_named():
    """A NaN written into a prop's mesh: refused with the mesh and the vertex named, before any area is
    computed (it read "every triangle has zero area" after a numpy warning)."""
    s = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    V, F = s.vertices.copy(), s.faces
    V[7] = np.nan
    with pytest.raises(IcapError, match=r"mesh 'Prop': vertex 7 not finite \(NaN or inf\)"):
        convert.clean_mesh(V, F, "Prop")
