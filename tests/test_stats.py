import numpy as np
import pytest

from bench.verdicts.stats import iqm, probability_of_improvement, probability_of_improvement_ci, stratified_bootstrap_ci


def test_iqm_by_hand():
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)      # mean of 3, 4, 5, 6
    assert iqm([0, 0, 0, 100]) == pytest.approx(0.0)                 # the outlier is trimmed


def test_probability_of_improvement_by_hand():
    # pairs (1,0) win, (1,2) loss, (2,0) win, (2,2) tie -> (1 + 0 + 1 + 0.5) / 4
    assert probability_of_improvement({"a": [1, 2]}, {"a": [0, 2]}) == pytest.approx(0.625)
    # averaged over tasks
    assert probability_of_improvement({"a": [1], "b": [0]}, {"a": [0], "b": [1]}) == pytest.approx(0.5)


def test_bootstrap_is_seeded_and_stratified():
    scores = {"t1": np.array([0.0, 0.2, 0.4, 0.9]), "t2": np.array([1.0, 0.5, 0.7])}
    a, b = stratified_bootstrap_ci(scores), stratified_bootstrap_ci(scores)
    assert a == b
    point, lo, hi = a
    assert lo <= point <= hi and lo < hi
    const = stratified_bootstrap_ci({"t": np.ones(5)})
    assert const == (1.0, 1.0, 1.0)
    p1 = probability_of_improvement_ci({"t": [1, 2, 3]}, {"t": [0, 1, 2]})
    assert p1 == probability_of_improvement_ci({"t": [1, 2, 3]}, {"t": [0, 1, 2]})
    assert p1[1] <= p1[0] <= p1[2]
