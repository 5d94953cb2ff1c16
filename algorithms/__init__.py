"""Learning algorithms of idve-bench (tabular in ``algorithms.tabular``)."""
