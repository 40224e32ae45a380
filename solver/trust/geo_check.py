"""The trust check of a gmsh ``.geo`` script: gmsh's own lexical rules, then an allow-list.

A scene's ``.geo`` may come from a stranger, and gmsh's script language reaches the system
(``SystemCall``), other files (``Include``, ``Merge``, ``ListFromFile``, ``Save``, ``Print``),
the environment (``GetEnv``) and ONELAB. The check reads the whole file as gmsh's lexer does
(``src/parser/Gmsh.l``):

* comments ``// ...`` to the end of the line and ``/* ... */``, outside strings only;
* strings between ``"`` and ``"`` or ``'`` and ``'``: no escapes, and they may span lines;
* words ``[A-Za-z_][A-Za-z0-9_]*``: a word in gmsh's keyword list is that keyword, any other
  word is a name (a variable, or a command the grammar reads by name such as ``SystemCall``).

Then every keyword must be in :data:`KEYWORDS` (geometry, booleans, transforms, physical
groups, mesh constraints, loops, macros and arithmetic), every keyword of gmsh's list outside
it is refused; a name that begins a statement must be assigned (``=``, ``+=``, ``[``, ``(``,
...), an option of ``Mesh.`` or ``Geometry.``, or one of :data:`STATEMENT_NAMES`; ``Include``
and ``Merge`` must name a literal file in the script's folder, which is checked the same way
whatever its name (a ``Merge`` of a gmsh mesh file, one starting with ``$MeshFormat``, is
data). Everything else is refused with the file, the line and the word.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from solver.errors import MeshError

__all__ = ["GMSH_KEYWORDS", "KEYWORDS", "STATEMENT_NAMES", "Token", "check_geo_script",
           "tokens"]

KEYWORDS = frozenset("""
Abs Acos Affine ArcCos ArcSin ArcTan ArcTan2 Asin Atan Atan2 BSpline Bezier Block Box
BooleanCoherence BooleanCommon BooleanCut BooleanDifference BooleanFragments BooleanFuse
BooleanIntersection BooleanSection BooleanUnion BoundingBox Call CatmullRom Ceil CenterOfMass
Chamfer Characteristic Circle Coherence Color Compound Cone Cos Cosh Curve Cylinder Degenerated
Delete Dilate Disk Ellipse Ellipsis Ellipsoid Elliptic Else ElseIf EndFor EndIf Exp Extrude
Fabs Field Fillet Floor Fmod For Function Hole Hypot If In Intersect Knots Layers Length
LinSpace Line Log Log10 LogSpace Macro Mass Max MeshAlgorithm MeshSize MeshSizeFromBoundary Min
Modulo Normal Nurbs Order Parametric Periodic Physical Pi Plane Point PolarSphere Quadric
QuadTriAddVerts QuadTriNoNewVerts Rand RecombLaterals Recombine Rectangle Recursive Return
Reverse ReverseMesh Rotate Round Ruled ScaleLastLayer SetFactory Sin Sinh Slide Smoother Sphere
Spline Split Sprintf Sqrt Str StrCat StrCmp StrFind StrLen StrReplace StrSub Surface Symmetry
Tan Tanh ThickSolid ThruSections Torus TransfQuadTri Transfinite Translate Unique Using Volume
Wedge Wire newc newcl newf newl newll newp newreg news newsl newv
""".split())
"""The gmsh keywords a scene's ``.geo`` may use: shapes, booleans, transforms, physical groups,
mesh constraints, loops and macros, arithmetic and string formatting."""

GMSH_KEYWORDS = KEYWORDS | frozenset("""
Abort AbsolutePath AdaptMesh Alias AliasWithOptions Append Betti ClassifySurfaces CodeName
Cohomology ColorTable Combine Coordinates CopyOptions Cpu CreateGeometry CreateTopology
CurrentDir CurrentDirectory CurrentFileName DefineConstant DefineNumber DefineString
DimNameSpace DirName Draw Error Euclidian Exists Exit FileExists Find FixRelativePath
GMSH_MAJOR_VERSION GMSH_MINOR_VERSION GMSH_PATCH_VERSION GeoEntity GetEnv GetForced
GetForcedStr GetNumber GetString GetStringValue GetValue GmshExecutableName HealShapes Hide
Homology INTERPOLATION_SCHEME Levelset List ListFromFile LowerCase LowerCaseIn MPI_Rank MPI_Size
MatrixOfInertia Memory N2S NameStruct NameToString NewModel OnelabAction OnelabRun Parent
Plugin Printf RecombineMesh RefineMesh RelocateMesh RenumberMeshElements RenumberMeshNodes
ReorientMesh S2N SetChanged SetMaxTag SetNumber SetPartition SetString SetTag Sewing
ShapeFromFile Show StrChoice StrPrefix StrRelative StringToName Struct SyncModel T2 T3 TIME
TestLevel TextAttributes Today TotalMemory TransformMesh UndefineConstant UnsplitWindow
UpperCase Warning
""".split())
"""Every keyword of gmsh's lexer (``Gmsh.l``, gmsh 4.x); those outside :data:`KEYWORDS` reach
files, the environment, ONELAB, the GUI or the mesh itself, and are refused."""

STATEMENT_NAMES = frozenset({"Background", "Duplicata", "Include", "Merge"})
"""Names (not keywords) that may begin a statement without being assigned: ``Background
Field = n``, ``Duplicata { ... }`` and the file inclusions (checked separately)."""

OPTION_NAMESPACES = frozenset({"Mesh", "Geometry"})
"""The option categories a script may set (``Mesh.MeshSizeMax = 0.1``)."""

_ASSIGN_OPS = frozenset({"=", "+=", "-=", "*=", "/=", "++", "--"})
_CLOSING = {"(": ")", "[": "]", "{": "}"}
_PUNCT = re.compile(r"\+=|-=|\*=|/=|\+\+|--|::|\.\.\.|\|\||&&|==|!=|<=|>=|<<|>>|.", re.DOTALL)
_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NUMBER = re.compile(r"(\d+\.?\d*|\.\d+)([Ee][-+]?\d+)?")
_SPACE = re.compile(r"[ \t\n\r\f\v]+")


@dataclass(frozen=True)
class Token:
    """A lexical token: ``kind`` is ``word``, ``string``, ``number`` or ``punct``."""

    kind: str
    text: str
    line: int


def _skip(text: str, i: int, end: str, what: str, line: int) -> int:
    """The index after ``end`` searched from ``i`` (refused if the file ends first)."""
    j = text.find(end, i)
    if j < 0:
        raise MeshError(f"line {line}: unterminated {what}")
    return j + len(end)


def tokens(text: str) -> Iterator[Token]:
    """The tokens of a gmsh script, by gmsh's lexical rules (comments and spaces dropped)."""
    i, line = 0, 1
    while i < len(text):
        start = i
        if m := _SPACE.match(text, i):
            i = m.end()
        elif text.startswith("//", i):
            j = text.find("\n", i)
            i = len(text) if j < 0 else j
        elif text.startswith("/*", i):
            i = _skip(text, i + 2, "*/", "comment", line)
        elif text[i] in "\"'":
            i = _skip(text, i + 1, text[i], "string", line)
            yield Token("string", text[start + 1:i - 1], line)
        elif m := _WORD.match(text, i):
            i = m.end()
            yield Token("word", m.group(0), line)
        elif m := _NUMBER.match(text, i):
            i = m.end()
            yield Token("number", m.group(0), line)
        else:
            m = _PUNCT.match(text, i)
            assert m is not None
            i = m.end()
            yield Token("punct", m.group(0), line)
        line += text.count("\n", start, i)


_ENDS = frozenset({";", "}", "Else", "EndIf", "EndFor", "Return"})
_STRING_KEYWORDS = frozenset({"Sprintf", "Str", "StrCat", "StrReplace", "StrSub"})


def _statement_starts(toks: list[Token]) -> set[int]:
    """Indices of the tokens that may begin a statement.

    After ``;``, ``}``, ``Else``, ``EndIf``, ``EndFor``, ``Return``, the file's start, the name
    of a ``Macro``/``Function``, and the closing parenthesis of the condition of ``If``,
    ``ElseIf`` and of a ``For (a:b)``.
    """
    starts, depth, opener = {0}, 0, -1
    for k, tok in enumerate(toks):
        if tok.text in _ENDS:
            starts.add(k + 1)
        if tok.text in ("Macro", "Function"):
            starts.add(k + 2)
        if tok.text in ("If", "ElseIf", "For") and k + 1 < len(toks) and toks[k + 1].text == "(":
            opener, depth = k + 1, 0
        if opener >= 0 and k >= opener:
            depth += {"(": 1, ")": -1}.get(tok.text, 0)
            if depth == 0:
                starts.add(k + 1)
                opener = -1
    return starts


def _is_command(toks: list[Token], k: int) -> bool:
    """A name followed by a string, a number or a string function is a command by name.

    (A variable never is: in an expression it is followed by an operator, a comma or a
    bracket; ``SystemCall "..."``, ``Sleep 5``, ``Mesh 3``, ``Include StrCat(...)`` are.)
    """
    if k + 1 >= len(toks) or (k > 0 and toks[k - 1].text == "Using"):
        return False  # the end, or "Using Progression 1.2" of a transfinite curve
    nxt = toks[k + 1]
    return nxt.kind in ("string", "number") or nxt.text in _STRING_KEYWORDS


def _closing(toks: list[Token], j: int) -> int:
    """The index of the bracket that closes the one at ``j`` (``len(toks)`` if none)."""
    depth, opening, closing = 0, toks[j].text, _CLOSING[toks[j].text]
    for m in range(j, len(toks)):
        depth += (toks[m].text == opening) - (toks[m].text == closing)
        if depth == 0:
            return m
    return len(toks)


def _is_assignment(toks: list[Token], k: int) -> bool:
    """Whether the name at ``k`` is assigned: ``x = ...``, ``x[] += ...``, ``x~{i}(2) = ...``."""
    j = k + 1
    while j < len(toks) and toks[j].text in ("(", "[", "{", "~"):
        j = j + 1 if toks[j].text == "~" else _closing(toks, j) + 1
    return j < len(toks) and toks[j].text in _ASSIGN_OPS


def _refuse(path: Path, tok: Token, why: str) -> MeshError:
    return MeshError(f"{path}:{tok.line}: {why}; pass --trust-scene to allow it")


def check_geo_script(path: Path, seen: frozenset[Path] = frozenset()) -> None:
    """Refuse a ``.geo`` (and what it includes or merges) outside the allow-list.

    Raises:
        MeshError: naming the file, the line and the word or the file refused.
    """
    text = path.read_text(errors="replace")
    try:
        toks = list(tokens(text))
    except MeshError as e:
        raise MeshError(f"{path}:{str(e).removeprefix('line ')}") from None
    starts = _statement_starts(toks)
    for k, tok in enumerate(toks):
        if tok.kind != "word":
            continue
        following = toks[k + 1].text if k + 1 < len(toks) else ""
        if tok.text in GMSH_KEYWORDS:
            if tok.text not in KEYWORDS:
                raise _refuse(path, tok, f"the .geo keyword {tok.text!r} is refused (it can "
                              "reach the system, other files or the mesh)")
        elif tok.text in ("Include", "Merge"):
            _check_inclusion(path, toks, k, seen | {path.resolve()})
        elif _is_command(toks, k):
            raise _refuse(path, tok, f"the .geo command {tok.text!r} is refused (it can reach "
                          "the system or other files)")
        elif k in starts:
            _check_statement(path, toks, k, following)


def _check_statement(path: Path, toks: list[Token], k: int, following: str) -> None:
    """A name that begins a statement: assigned, an option, or an allowed statement."""
    tok = toks[k]
    if following == ".":
        if tok.text not in OPTION_NAMESPACES:
            raise _refuse(path, tok, f"the options {tok.text}.* are refused (only "
                          "Mesh.* and Geometry.*)")
        return
    if tok.text in STATEMENT_NAMES or _is_assignment(toks, k):
        return
    raise _refuse(path, tok, f"the .geo command {tok.text!r} is refused (it can reach the "
                  "system or other files)")


def _check_inclusion(path: Path, toks: list[Token], k: int, seen: frozenset[Path]) -> None:
    """``Include "f";`` / ``Merge "f";``: a literal file in the folder, checked in turn."""
    tok = toks[k]
    name = toks[k + 1] if k + 1 < len(toks) else tok
    end = toks[k + 2].text if k + 2 < len(toks) else ""
    if name.kind != "string" or end != ";":
        raise _refuse(path, tok, f"{tok.text} must name a literal file followed by ';'")
    target = (path.parent / name.text).resolve()
    if target.parent != path.parent.resolve() or not target.is_file():
        raise _refuse(path, tok, f"{name.text!r} is not a file in the .geo's folder")
    if target in seen:
        return
    with target.open("rb") as f:
        if tok.text == "Merge" and f.read(11) == b"$MeshFormat":
            return  # a gmsh mesh file: read as data
    check_geo_script(target, seen)
