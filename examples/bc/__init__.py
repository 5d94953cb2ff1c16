"""Behaviour cloning for both halves, as a method from outside the package (a plug-in).

``BC`` holds two passports (``algorithms.passport.Method``), one per half; the bench takes the one of the target's
half. Nothing here is part of idve-bench: put ``examples`` on the path and name ``bc:BC``:

    PYTHONPATH=examples python -m bench.run table1 --methods idve_code,fdvl,bc:BC --seeds 2 --out DIR
    PYTHONPATH=examples python -m bench.run table2 --profile toy --tasks point-wall --methods fdvl,bc:BC --out DIR

BC imitates the expert's moves and learns no constraint (it flags nothing): a baseline of offline imitation.
"""

from algorithms.passport import Method

BC = (
    # the expert's most frequent move in each state it visited (examples/bc/tabular.py)
    Method("bc", "BC (expert)", 1, "tabular", "bc.tabular", "train", "BCConfig", tags=("table1", "table6")),
    # a Gaussian actor fit by maximum likelihood to the expert's actions (examples/bc/deep.py)
    Method("bc", "BC (expert)", 1, "deep", "bc.deep", "BC", "BCConfig", tags=("table2", "fig6")),
)
