"""gmsh meshes: the box generator's groups and .msh files with physical groups."""

from __future__ import annotations

from mpi4py import MPI

import dolfinx.fem
import numpy as np
import pytest
import ufl
from conftest import ROOT, make_scene, write_gmsh_box

from solver.mesh import distribute as meshes
from solver.trust.policy import check_geo


def global_sum(mesh, form):
    return mesh.comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(form)), op=MPI.SUM)


def test_box_generator_tags_every_face_and_the_volume():
    md = meshes.box((2.0, 0.5, 0.25), 0.125)
    assert set(md.groups) == {*meshes.BOX_FACES, "body"}
    mesh = md.mesh
    assert global_sum(mesh, 1.0 * ufl.dx(domain=mesh)) == pytest.approx(0.25)
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=md.facet_tags)
    areas = {"xmin": 0.125, "xmax": 0.125, "ymin": 0.5, "ymax": 0.5, "zmin": 1.0, "zmax": 1.0}
    x = ufl.SpatialCoordinate(mesh)
    for name, area in areas.items():
        tag = md.groups[name][1]
        assert global_sum(mesh, 1.0 * ds(tag)) == pytest.approx(area), name
        axis, side = "xyz".index(name[0]), name[1:]
        coord = 0.0 if side == "min" else (2.0, 0.5, 0.25)[axis]
        assert global_sum(mesh, (x[axis] - coord) ** 2 * ds(tag)) == pytest.approx(0, abs=1e-20)
    local = md.facets("xmin")
    assert local.dtype == np.int32


def test_reference_msh_file_with_physical_groups():
    md = meshes.read_msh(ROOT / "meshes" / "cantilever_h0.05.msh")
    assert md.mesh.topology.index_map(3).size_global == 434
    assert {"body", "xmin", "xmax"} <= set(md.groups)


def test_missing_group_lists_the_groups():
    md = meshes.box((1.0, 1.0, 1.0), 0.5)
    with pytest.raises(meshes.MeshError, match="no facet group 'left'; its groups are: body"):
        md.facets("left")


def test_msh_problems_are_reported(shared_tmp):
    with pytest.raises(meshes.MeshError, match="does not exist"):
        meshes.read_msh(shared_tmp / "none.msh")
    garbage = shared_tmp / "garbage.msh"
    if MPI.COMM_WORLD.rank == 0:
        garbage.write_text("this is not a mesh\n")
    MPI.COMM_WORLD.barrier()
    with pytest.raises(meshes.MeshError, match=r"garbage\.msh"):
        meshes.read_msh(garbage)


def test_hexahedral_mesh_is_refused(shared_tmp):
    path = shared_tmp / "hex.msh"
    write_gmsh_box(path, hexahedra=True, groups=True)
    with pytest.raises(meshes.MeshError, match="only 4-node tetrahedra are supported"):
        meshes.read_msh(path)


def test_mesh_without_physical_groups_is_refused(shared_tmp):
    path = shared_tmp / "nogroups.msh"
    write_gmsh_box(path, hexahedra=False, groups=False)
    with pytest.raises(meshes.MeshError, match="no volume physical group"):
        meshes.read_msh(path)


MESHES = ROOT / "meshes"


@pytest.mark.parametrize(("name", "resolution", "volume", "groups", "rel"), [
    ("beam", 0.05, 1.0 * 0.1 * 0.1, {"xmin": 0.01, "xmax": 0.01, "zmin": 0.1}, 1e-12),
    ("cook", 0.004, 1.44e-3 * 0.01, {"clamped": 0.044 * 0.01, "loaded": 0.016 * 0.01,
                                     "front": 1.44e-3, "back": 1.44e-3}, 1e-12),
    ("ball", 0.03, 4 / 3 * np.pi * 0.1**3, {"surface": 4 * np.pi * 0.1**2}, 0.05),
    ("bracket", 0.006, 0.1 * 0.04 * 0.01 + 0.01 * 0.04 * 0.07 - np.pi * 0.008**2 * 0.01,
     {"wall": 0.04 * 0.08, "tip": 0.04 * 0.01, "hole": 2 * np.pi * 0.008 * 0.01}, 0.03),
])
def test_the_geo_sources_mesh_with_their_documented_groups(name, resolution, volume, groups,
                                                           rel):
    """Volumes and group areas against the geometry (curved shapes: within the facetting)."""
    from solver.scene import MeshSpec

    md = meshes.from_spec(MeshSpec(file=MESHES / f"{name}.geo", resolution=resolution))
    mesh = md.mesh
    assert md.groups["body"][0] == 3
    assert global_sum(mesh, 1.0 * ufl.dx(domain=mesh)) == pytest.approx(volume, rel=rel)
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=md.facet_tags)
    for group, area in groups.items():
        got = global_sum(mesh, 1.0 * ds(md.groups[group][1]))
        assert got == pytest.approx(area, rel=rel), f"{name}: {group}"


@pytest.mark.parametrize("text", [
    'SystemCall "touch /tmp/owned";',
    'NonBlockingSystemCall "echo x";',
    'systemcall("echo x");',
    'OnelabRun("x", "y");',
    'Merge "/etc/passwd";',
    'Include "../outside.geo";',
    'Merge StrCat("a", ".geo");',
    'Printf("x") > "/tmp/owned";',
    'x = GetEnv("HOME");',
    '/* fine */ Sleep 1e9;',
])
def test_a_geo_that_reaches_the_system_or_other_files_is_refused(tmp_path, text):
    geo = tmp_path / "bad.geo"
    geo.write_text(f'SetFactory("OpenCASCADE");\nBox(1) = {{0, 0, 0, 1, 1, 1}};\n{text}\n')
    with pytest.raises(meshes.MeshError, match=r"bad\.geo:3: .*--trust-scene") as err:
        check_geo(geo)
    assert "\n" not in str(err.value)


def test_comments_strings_and_local_includes_are_allowed(tmp_path):
    (tmp_path / "part.geo").write_text("Box(1) = {0, 0, 0, 1, 1, 1};\n")
    geo = tmp_path / "ok.geo"
    geo.write_text('SetFactory("OpenCASCADE"); // SystemCall "rm -rf /" in a comment\n'
                   '/* OnelabRun */ Include "part.geo";\nPhysical Volume("SystemCall") = {1};\n')
    check_geo(geo)
    (tmp_path / "part.geo").write_text('SystemCall "echo x";\n')
    with pytest.raises(meshes.MeshError, match=r"part\.geo:1"):
        check_geo(geo)


def test_a_probe_on_a_curved_surface_moves_onto_the_faceted_mesh(capsys):
    """Points of the ball's sphere lie outside its faceted mesh (up to about 1 mm here).

    Within ``PROBE_SNAP`` of the bounding-box diagonal they move onto the mesh, a warning says
    how far; a point farther out is still an error.
    """
    spec = make_scene(mesh={"file": str(ROOT / "meshes" / "ball.geo"),
                            "resolution": 0.025}).mesh
    mesh = meshes.from_spec(spec, MPI.COMM_WORLD).mesh
    rng = np.random.default_rng(1)
    directions = rng.normal(size=(20, 3))
    on_sphere = 0.1 * directions / np.linalg.norm(directions, axis=1)[:, None] + [0, 0, 0.1]
    probes = {f"p{i}": p for i, p in enumerate(on_sphere)}
    _, _, moved = meshes.locate_points(mesh, probes)
    shift = np.linalg.norm(moved - on_sphere, axis=1)
    limit = meshes.PROBE_SNAP * np.sqrt(3) * 0.2
    assert shift.max() > 0 and shift.max() <= limit, "some moved, none by more than the limit"
    assert np.linalg.norm(moved - [0, 0, 0.1], axis=1).max() <= 0.1 + 1e-12, "now on the mesh"
    if MPI.COMM_WORLD.rank == 0:
        warnings = [w for w in capsys.readouterr().err.splitlines() if "outside the mesh" in w]
        assert len(warnings) == int((shift > 0).sum())
        assert warnings[0].startswith("warning: output.probes.p")
    with pytest.raises(meshes.MeshError, match="far lie"):
        meshes.locate_points(mesh, {"far": [0.0, 0.0, 0.3]})


def test_the_meshes_readme_lists_every_shipped_mesh():
    listed = (ROOT / "meshes" / "README.md").read_text()
    shipped = sorted(p.name for p in (ROOT / "meshes").iterdir() if p.suffix in (".geo", ".msh"))
    assert shipped and all(f"`{name}`" in listed for name in shipped), shipped


def _two_boxes_msh(path, groups, clear_second=False):
    """Two meshed unit boxes (volumes 1 and 2), with the volume groups ``name -> [tags]``."""
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
        gmsh.model.occ.addBox(3, 0, 0, 1, 1, 1)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", 0.5)
        gmsh.model.mesh.generate(3)
        if clear_second:
            gmsh.model.mesh.clear([(3, 2)])
        for name, tags in groups.items():
            gmsh.model.setPhysicalName(3, gmsh.model.addPhysicalGroup(3, tags), name)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()


@pytest.mark.parametrize(("case", "needle"), [
    ("twice", "cells are in two volume groups, 'a' and 'b'; give each cell one"),
    ("empty", "the volume group 'b' has no cells"),
])
def test_a_msh_whose_volume_groups_overlap_or_are_empty_is_one_line(shared_tmp, case, needle):
    """A cell in two groups corrupted dolfinx's heap; an empty group failed an assertion."""
    path = shared_tmp / f"{case}.msh"
    if MPI.COMM_WORLD.rank == 0:
        if case == "twice":
            _two_boxes_msh(path, {"a": [1, 2], "b": [2]})
        else:
            _two_boxes_msh(path, {"a": [1], "b": [2]}, clear_second=True)
    MPI.COMM_WORLD.barrier()
    with pytest.raises(meshes.MeshError) as err:
        meshes.read_msh(path)
    assert str(err.value) == f"{path}: {needle}"
