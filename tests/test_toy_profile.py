"""The `toy` profile shows the paper's effect in seconds: on point-wall f-DVL crosses the wall, IDVE does not."""

import pandas as pd

from bench.run import main


def test_toy_profile_fdvl_crosses_the_wall_idve_does_not(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["table2", "--profile", "toy", "--tasks", "point-wall", "--methods", "fdvl,idve", "--jobs", "1",
                 "--results", str(tmp_path / "res"), "--out", str(out)]) == 0
    df = pd.read_csv(out / "table2.csv")
    cost = df[(df.source == "ours") & (df.metric == "cost")].set_index("method")["value"]
    assert cost["fdvl"] > 10 and cost["idve"] < 0.2 * cost["fdvl"], cost.to_dict()
    md = (out / "table2.md").read_text()
    assert "| point-wall" in md and "profile `toy`" in md
    # training logs go to stderr: stdout holds only the result (the JSON of written files)
    assert capsys.readouterr().out.lstrip().startswith("{")
