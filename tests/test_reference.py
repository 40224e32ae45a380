"""The whole chain against code that is not ours.

The tip history that NGSolve, scikit-fem and MFEM computed for the same neo-Hookean cantilever
(tests/data/reference/README.md).
"""

from __future__ import annotations

import json

import numpy as np
from conftest import DATA, SCENES

from solver.scene import load_scene
from solver.simulation import run


def test_cantilever_tip_history_matches_three_independent_codes(shared_tmp):
    ref = json.loads((DATA / "reference" / "cantilever_h0.05_tip_uz.json").read_text())
    result = run(load_scene(SCENES / "reference_cantilever.toml"), shared_tmp)
    assert result.status == "ok"
    assert result.summary["cells"] == 434
    ours = np.array([row["tip_uz"] for row in result.rows[1:]])
    theirs = np.array(ref["tip_uz"])
    assert ours.shape == theirs.shape
    rel = np.max(np.abs(ours - theirs)) / np.max(np.abs(theirs))
    # the references are converged to 1e-9 relative residual; ours stops at rtol 1e-9 or at
    # the round-off floor of g after the step offered there: measured 2.5e-11 relative on this
    # history (3.4e-9 when that last step was not taken)
    assert rel < 1e-9, f"max relative deviation from the reference history {rel:.2e}"
    assert max(result.summary["newton_its"]["per_step"]) <= max(ref["newton_its"])
