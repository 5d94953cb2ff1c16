"""The `toy` profile shows the paper's effect in seconds: on point-wall f-DVL crosses the wall, IDVE does not.

The IDVE run here is `idve_floor` (ours): on this toy the paper's `idve` also stays off the wall but flags most
expert moves, i.e. its record is marked degenerate (paper/DEVIATIONS.md, issue 11), so it is no evidence for the
claim. The mask itself (forced to ones or zeros, or read with the wrong sign) is tested in ``test_deep.py``.
"""

import json

import pandas as pd
import pytest


@pytest.fixture(scope="module")
def toy_point_wall(tmp_path_factory):
    """One ``table2 --profile toy`` on point-wall of f-DVL, the paper's IDVE and ``idve_floor`` (1.5k updates x 2
    seeds each), read by the tests of the toy's wall effect below: (output folder,
    results folder, what the command printed on stdout)."""
    import contextlib
    import io

    from bench.run import main

    base = tmp_path_factory.mktemp("toy")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["table2", "--profile", "toy", "--tasks", "point-wall", "--methods", "fdvl,idve_floor,idve",
                     "--jobs", "1", "--results", str(base / "res"), "--out", str(base / "out")])
    assert code == 0
    return base / "out", base / "res", stdout.getvalue()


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


def test_idve_avoids_the_wall_that_fdvl_runs_into(toy_point_wall):
    """Behaviour on the toy wall task (envs/point.py, like Blocked Half-Cheetah: running left pays more and
    crosses the wall): the same reward learner without the learned cost (f-DVL) runs into the wall, IDVE's
    learned cost keeps it out. The runs are the toy profile's (the shared fixture: 2x32 networks, 1.5k updates,
    seeds 1 and 2, 3 evaluation episodes)."""
    _, res, _ = toy_point_wall
    costs = {}
    for method in ("fdvl", "idve"):
        rec = json.loads(next(res.glob(f"continuous/{method}/point-wall/*/*/record.json")).read_text())
        assert rec["config"]["hidden"] == [32, 32] and rec["seeds"] == [1, 2]
        costs[method] = rec["final"]["mean"]["cost"]
    assert costs["fdvl"] > 10 and costs["idve"] < 0.2 * costs["fdvl"], costs
