r"""The ``.geo`` trust check (:mod:`solver.trust.geo_check`): gmsh's lexical rules, the allow-list.

Every way around the previous check (comments stripped before strings, ``\"`` read as an
escape, line by line, any second ``Include`` on a line with a literal one, included files
checked only by their name) is a case here, with the scripts a user writes that must pass.
"""

from __future__ import annotations

import pytest
from conftest import ROOT

from solver.errors import MeshError
from solver.trust.geo_check import GMSH_KEYWORDS, KEYWORDS, tokens
from solver.trust.policy import check_geo

HEAD = 'SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 1};\n'

ATTACKS = {
    "a URL in a string, then a command": 'Physical Surface("see http://example.org/x") = {2};'
                                         ' SystemCall "id > M";',
    "// inside a string": 'Physical Surface("a // b") = {1}; SystemCall "id";',
    "/* inside a string": 'Physical Surface("/*") = {1}; SystemCall "id"; // */',
    "a backslash is no escape": 'Physical Surface("a\\") = {1}; SystemCall "id"; //"',
    "a string spanning lines": 'Physical Surface("a\nb") = {1};\nSystemCall "id";',
    "a carriage return in a string": 'Physical Surface("a\rb") = {1}; SystemCall "id";',
    "single quotes": "Physical Surface('x') = {1}; SystemCall 'id';",
    "a second Include built by StrCat": 'Include "part.geo"; Include StrCat("pa", "rt.geo");',
    "a command in an If": 'If (1) SystemCall "id"; EndIf',
    "a command after EndIf": 'If (0) x = 1; EndIf SystemCall "id";',
    "a command in a macro": 'Macro m SystemCall "id"; Return Call m;',
    "a command with parentheses": 'SystemCall("id");',
    "lower case is another name, still a command": 'systemcall("id");',
    "meshing inside the script": "Mesh 3;",
    "a sleep": "Sleep 1e9;",
    "the environment": 'x = GetEnv("HOME");',
    "a file read into a list": 'x() = ListFromFile("/etc/passwd");',
    "Printf to a file": 'Printf("x") > "/tmp/owned";',
    "ONELAB": 'OnelabRun("x", "y");',
    "General options": "General.NumThreads = 64;",
    "an unterminated string": 'Physical Surface("x) = {1};',
    "an unterminated comment": "/* SystemCall",
}


@pytest.mark.parametrize("case", list(ATTACKS))
def test_every_way_around_the_old_check_is_refused(case, tmp_path):
    (tmp_path / "part.geo").write_text("x = 1;\n")
    geo = tmp_path / "bad.geo"
    geo.write_text(HEAD + ATTACKS[case] + "\n")
    with pytest.raises(MeshError, match=r"bad\.geo:\d+: (unterminated|.*--trust-scene)") as err:
        check_geo(geo)
    assert "\n" not in str(err.value)
    assert int(str(err.value).split(":")[1]) >= 3, "the line of the refused word"


@pytest.mark.parametrize("name", ["x.txt", "x.GEO", "x.pos", "x.msh"])
def test_an_included_or_merged_file_is_checked_whatever_its_name(name, tmp_path):
    (tmp_path / name).write_text('SystemCall "id";\n')
    for command in ("Include", "Merge"):
        geo = tmp_path / "bad.geo"
        geo.write_text(HEAD + f'{command} "{name}";\n')
        with pytest.raises(MeshError, match=rf"{name.replace('.', '[.]')}:1: .*SystemCall"):
            check_geo(geo)


def test_a_merged_gmsh_mesh_file_is_data(tmp_path):
    (tmp_path / "m.msh").write_text("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n")
    geo = tmp_path / "ok.geo"
    geo.write_text(HEAD + 'Merge "m.msh";\n')
    check_geo(geo)


def test_the_scripts_users_write_pass(tmp_path):
    for shipped in sorted((ROOT / "meshes").glob("*.geo")):
        check_geo(shipped)
    (tmp_path / "part.geo").write_text("Sphere(2) = {0.5, 0.5, 0.5, 0.1};\n")
    geo = tmp_path / "ok.geo"
    geo.write_text(HEAD + """// comments with SystemCall "x" /* and */ are comments
lc = 0.1; n[] = {1, 2}; n[] += 3; s~{1} = 2; i = 0; i++;
Include "part.geo";
For k In {1:3}
  Point(10 + k) = {k * lc, 0, 0, lc};
EndFor
If (lc > 0.05)
  Mesh.MeshSizeMax = lc;
Else
  Geometry.Tolerance = 1e-9;
EndIf
Macro Shift
  Translate {0, 0, 1} { Duplicata { Volume{2}; } }
Return
Call Shift;
Field[1] = Distance; Field[1].PointsList = {11, 12};
Background Field = 1;
Transfinite Curve {1} = 10 Using Progression 1.2;
BooleanUnion{ Volume{1}; Delete; }{ Volume{2}; Delete; }
Physical Volume(Sprintf("body %g", 1)) = {1};
Physical Surface(StrCat("x", "min")) = Surface In BoundingBox {-1e-6, -1, -1, 1e-6, 2, 2};
""")
    check_geo(geo)


def test_the_lexer_keeps_strings_whole_and_counts_lines():
    toks = list(tokens('a = "x // y\n/* z";\r\nb /* c\n d */ = 1e-3; // "e'))
    assert [t.text for t in toks] == ["a", "=", "x // y\n/* z", ";", "b", "=", "1e-3", ";"]
    assert [t.line for t in toks] == [1, 1, 1, 2, 3, 4, 4, 4]


def test_the_allow_list_is_a_part_of_gmsh_keywords():
    assert KEYWORDS < GMSH_KEYWORDS
    for word in ("SystemCall", "Include", "Merge", "Save", "Print", "Sleep"):
        assert word not in GMSH_KEYWORDS, "commands gmsh reads by name, not keywords"
    for word in ("GetEnv", "ListFromFile", "OnelabRun", "Printf", "ShapeFromFile", "Exit"):
        assert word in GMSH_KEYWORDS and word not in KEYWORDS
