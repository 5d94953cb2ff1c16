"""The `toy` profile shows the paper's effect in seconds: on point-wall f-DVL crosses the wall, IDVE does not.

The IDVE run here is `idve_floor` (ours): on this toy the paper's `idve` also stays off the wall but flags most
expert moves, i.e. its record is marked degenerate (paper/DEVIATIONS.md, issue 11), so it is no evidence for the
claim. The mask itself (forced to ones or zeros, or read with the wrong sign) is tested in ``test_deep.py``.
"""

import json

import pandas as pd


def test_toy_profile_fdvl_crosses_the_wall_idve_does_not(toy_point_wall):
    out, res, stdout = toy_point_wall     # table2 --profile toy on point-wall, methods fdvl, idve_floor (and idve)
    df = pd.read_csv(out / "table2.csv")
    cost = df[(df.source == "ours") & (df.metric == "cost")].set_index("method")["value"]
    assert cost["fdvl"] > 10 and cost["idve_floor"] < 0.2 * cost["fdvl"], cost.to_dict()
    rec = json.loads(next(res.glob("continuous/idve_floor/point-wall/*/*/record.json")).read_text())
    assert not rec["degenerate"], rec["degenerate_seeds"]      # it avoids the wall while its actor still learns
    md = (out / "table2.md").read_text()
    assert "| point-wall" in md and "profile `toy`" in md
    # training logs go to stderr: stdout holds only the result (the JSON of written files)
    assert stdout.lstrip().startswith("{")
