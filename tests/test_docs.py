"""The documentation site: built warning-free, every internal link resolving, seen in a browser.

Needs Debian's ``python3-sphinx``, ``python3-myst-parser``, ``furo`` (installed by the set-up)
and, for the browser's look, ``chromium`` (``.ci/run`` installs it and sets
``SOLVER_REQUIRE_BROWSER=1``, which turns a missing browser into a failure).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest
from conftest import ROOT

for _module in ("sphinx", "myst_parser", "furo"):  # the set-up installs them (not Debian 13's leg)
    pytest.importorskip(_module)
CHROMIUM = shutil.which("chromium")
if CHROMIUM is None and os.environ.get("SOLVER_REQUIRE_BROWSER") == "1":
    raise RuntimeError("SOLVER_REQUIRE_BROWSER=1 but chromium is not installed")
pytestmark = pytest.mark.serial


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("html")
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html",
                           "-q", str(ROOT / "docs"), str(out)], capture_output=True, text=True,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stderr.strip() == "", "a warning-free build"
    return out


def test_the_site_has_every_page_and_no_broken_internal_link(site):
    pages = {p.relative_to(site).as_posix() for p in site.rglob("*.html")}
    for page in ("index", "getting-started", "scenes", "outputs", "contact", "solvers",
                 "performance", "studies", "trust", "architecture", "api"):
        assert f"{page}.html" in pages
    demos = {p.stem for p in (ROOT / "demos").glob("*.py")}
    assert {p[len("demos/"):-len(".html")] for p in pages if p.startswith("demos/")} == demos
    # the key table is generated into the scenes page, the docstrings into the API page
    assert "reaction_moment_" in (site / "outputs.html").read_text()
    assert "cauchy_stress" in (site / "scenes.html").read_text()
    assert "Return the first Piola-Kirchhoff stress" in (site / "api.html").read_text()


def test_sphinx_with_the_sites_configuration_fails_on_a_missing_page_and_anchor(tmp_path):
    """The site's own build (``-W``) is its link check: MyST resolves every internal link."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "index.md").write_text("# Index\n\n```{toctree}\nb\n```\n\n"
                                  "[b](b.md#here) [c](c.md) [top](#top) [ok](b.md#there)\n")
    (src / "b.md").write_text("# There\n")
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html",
                           "-q", "-c", str(ROOT / "docs"), str(src), str(tmp_path / "html")],
                          capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode != 0
    missing = sorted(line.rsplit(": ", 1)[-1] for line in proc.stderr.splitlines()
                     if "index.md" in line and "reference target not found" in line)
    assert missing == ["#top", "b.md#here", "c.md"], proc.stderr[-2000:]


def test_each_demo_page_has_every_code_line_of_its_script_and_no_cell_marker(site):
    """The conversion by jupytext: code in ``python`` fences, the comments as text, no ``# +``."""
    sys.path.insert(0, str(ROOT / "docs" / "_ext"))
    from demo_pages import to_markdown

    for script in sorted((ROOT / "demos").glob("*.py")):
        page = to_markdown(script)
        code = [line for line in script.read_text().splitlines()
                if line.strip() and not line.startswith("#")]
        assert all(line in page for line in code), script.name
        assert "\n# +\n" not in page and "\n# -\n" not in page, script.name
        assert page.count("```python") >= 1 and "jupytext" not in page.split("\n", 1)[0]


def _browser(*args):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
           "--virtual-time-budget=8000", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed")
def test_a_browser_shows_the_index_with_its_navigation_and_renders_the_math(site):
    index = _browser("--dump-dom", (site / "index.html").as_uri()).stdout
    assert 'class="sidebar-drawer"' in index and "Scene files" in index, "the theme's navigation"
    dom = _browser("--dump-dom", (site / "demos" / "contact.html").as_uri()).stdout
    if (ROOT / "docs" / "conf.py").read_text().count("_LOCAL_MATHJAX") and \
            os.path.isfile("/usr/share/javascript/mathjax/MathJax.js"):
        assert dom.count('class="MathJax_Display"') >= 1, "display math typeset offline"


def test_the_readme_is_a_front_page_whose_scene_runs(tmp_path):
    """At most 250 lines; its first scene is valid and runs (two steps) as it is printed."""
    import re
    import tomllib

    from solver.scene import parse_scene
    from solver.simulation import run

    readme = (ROOT / "README.md").read_text()
    assert readme.count("\n") <= 250
    assert "make demo" in readme.splitlines()[3] and "make test" in readme.splitlines()[4]
    text = re.search(r"```toml\n(.*?)```", readme, re.S).group(1)
    data = tomllib.loads(text)
    assert data["time"]["end"] == 0.5, "--set time.dt keeps the simulated time of the example"
    data["time"]["steps"] = 2
    del data["time"]["end"]
    result = run(parse_scene(data, ROOT), tmp_path / "out")
    assert result.status == "ok"
    assert result.rows[-1]["reaction_xmin_z"] > 0 and result.rows[-1]["tip_uz"] < 0
    assert (tmp_path / "out" / "displacement.xdmf").read_text().count('Name="von_mises"') == 3
    for page in re.findall(r"\]\((docs/[^)#]+)\)", readme):
        assert (ROOT / page).is_file(), page


def test_the_scenes_page_example_of_parts_runs(tmp_path):
    """The two balls placed from one ``.geo``: two bodies, two materials, as printed."""
    import re
    import tomllib

    from solver.scene import parse_scene
    from solver.simulation import run

    page = (ROOT / "docs" / "scenes.md").read_text()
    data = tomllib.loads(re.search(r"## Scenes from parts.*?```toml\n(.*?)```", page, re.S)[1])
    data["time"]["steps"] = 2
    data["output"] = {"xdmf": False}
    result = run(parse_scene(data, ROOT), tmp_path / "out")
    assert result.status == "ok"
    bodies = result.summary["bodies"]
    assert [b["material"]["model"] for b in bodies] == ["neo-hookean", "mooney-rivlin"]
    assert bodies[0]["volume"] == pytest.approx(bodies[1]["volume"], rel=1e-12)
    assert result.rows[0]["right_com_x"] == pytest.approx(0.06, abs=1e-3)
