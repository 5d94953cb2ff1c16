"""The compiled whole update (algorithms.deep.compiled_update) against the eager ``agent.update``, update for update:
the same losses and the same parameters (to rounding) through the warm-up, the buffer refreshes and the violation
term, and a checkpoint that loads into an eager agent. The default suite traces the graph with the ``eager``
backend (the graph's maths, seconds); ``-m slow`` compiles it with inductor for every configuration (minutes)."""

from dataclasses import replace

import pytest
import torch

from algorithms.deep.compiled_update import TENSOR_FIELDS, compile_update
from algorithms.deep.fdvl import FDVL, FDVLConfig
from algorithms.deep.idve import IDVE, IDVE_CODE, IDVE_FLOOR, IDVE_WO_A, IDVE_WO_S, IDVEConfig
from bench.execution.machine_speed import ACT_DIM, OBS_DIM, synthetic

SMALL = {"hidden": (16, 16), "batch_size": 32, "total_steps": 40}
SMALL_IDVE = {**SMALL, "warmup_steps": 4, "refresh_every": 6, "candidates": 64, "violation_k": 16, "buffer_size": 48}
CONFIGS = {"fdvl": FDVLConfig(), "idve": IDVEConfig(), "idve_code": IDVE_CODE, "idve_floor": IDVE_FLOOR,
           "idve_wo_s": IDVE_WO_S, "idve_wo_a": IDVE_WO_A}


@pytest.fixture(scope="module")
def data():
    return synthetic(torch.device("cpu"), n=1000)


def pair(name, backend, fused=True, **over):
    base = CONFIGS[name]
    cls = FDVL if name == "fdvl" else IDVE
    cfg = replace(base, **(SMALL if name == "fdvl" else SMALL_IDVE), **over)
    make = lambda: cls(cfg, OBS_DIM, ACT_DIM, [1, 2], torch.device("cpu"))  # noqa: E731
    return make(), compile_update(make(), backend, fused)


def assert_same_updates(eager, compiled, data, n, rtol=2e-5, atol=1e-7):
    """Losses and every parameter after each of ``n`` updates (the eager backend differs from eager torch by the
    rounding of Adam's step, ~1 ulp; inductor's fused loops by more)."""
    for step in range(n):
        le, lc = eager.update(data), compiled.update(data)
        assert list(le) == list(lc), step
        assert lc == pytest.approx(le, rel=rtol, abs=atol), step
        for name, module in eager.modules().items():
            for (pname, p), q in zip(module.named_parameters(), compiled.modules()[name].parameters()):
                torch.testing.assert_close(q, p, rtol=rtol, atol=atol, msg=f"step {step}: {name}.{pname}")
        for name, opt in eager.optimizers().items():
            assert compiled.optimizers()[name].param_groups[0]["lr"] == opt.param_groups[0]["lr"]
    assert compiled.step == eager.step == n


def test_compiled_graph_matches_eager_update_for_update_and_other_values_reuse_it(data):
    """IDVE through the warm-up, three buffer refreshes and the violation term; the float hyper-parameters enter
    as tensors, so a second agent with another lambda, alpha and temperature compiles nothing new; a checkpoint
    of the compiled agent resumes eagerly."""
    from torch._dynamo.testing import CompileCounter

    torch._dynamo.reset()
    counter = CompileCounter()            # counts the graphs, runs them eagerly
    eager, compiled = pair("idve", counter)
    assert_same_updates(eager, compiled, data, 20)
    graphs = counter.frame_count
    assert graphs == 2            # the warm-up, the update with the violation term (the buffer fills at its start)
    eager, compiled = pair("idve", counter, lam=0.6, alpha=-5.0, awr_temperature=1.0, awr_clip=50.0, tau=0.01)
    assert_same_updates(eager, compiled, data, 10)
    assert counter.frame_count == graphs
    assert {"lam", "alpha", "awr_temperature", "gamma"} <= set(TENSOR_FIELDS)
    resumed = IDVE(eager.cfg, OBS_DIM, ACT_DIM, [1, 2], torch.device("cpu"))
    resumed.load_state_dict(compiled.state_dict())
    for _ in range(4):
        assert resumed.update(data) == pytest.approx(eager.update(data), rel=1e-4, abs=1e-6)


@pytest.mark.parametrize("name", ["fdvl", "idve_code"])
@pytest.mark.parametrize("fused", [True, False])
def test_compiled_graph_matches_eager_for_fdvl_and_the_authors_code(name, fused, data):
    """f-DVL's update; the authors' IDVE (penalised reward side, least-likely buffer, V^c's next-value form); the
    fused graph (fewer, larger products: the default) and the agent's own sequence of network calls."""
    eager, compiled = pair(name, "eager", fused)
    assert compiled.update.fused is fused
    assert_same_updates(eager, compiled, data, 12)


@pytest.mark.parametrize("name, over", [("idve_floor", {}), ("idve_wo_s", {}),
                                        ("idve", {"flagged_moves": "dropped", "twin_q": False})])
def test_the_fused_graph_matches_eager_for_the_other_reward_sides(name, over, data):
    """The absorbing floor, the ablation without sparsity, and dropped moves with one Q^r network (Q^c stacked with
    the one target network)."""
    eager, compiled = pair(name, "eager", **over)
    assert compiled.update.fused
    assert_same_updates(eager, compiled, data, 12)


def test_the_compiled_update_refuses_what_it_does_not_cover():
    with pytest.raises(ValueError, match="precision"):
        compile_update(IDVE(replace(IDVEConfig(), precision="bf16", **SMALL_IDVE), OBS_DIM, ACT_DIM, [1],
                            torch.device("cpu")), "eager")


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CONFIGS))
def test_inductor_compiled_update_matches_eager_update_for_update(name, data):
    eager, compiled = pair(name, "inductor")
    assert_same_updates(eager, compiled, data, 16, rtol=1e-4, atol=1e-6)


def test_the_fused_updates_batches_are_the_eager_samplers_draws(data):
    """``Batches`` draws what ``OfflineData.mixed`` and ``ViolationBuffer.sample`` draw from the same generators
    (the same floats, one gather), and falls back to them where a subclass samples otherwise."""
    from algorithms.deep.common import seed_generators
    from algorithms.deep.compiled_update import Batches
    from algorithms.deep.idve import ViolationBuffer

    batches = Batches()
    gens_a, gens_b = seed_generators([3, 4], "batches"), seed_generators([3, 4], "batches")
    for _ in range(3):
        (expert_a, batch_a), (expert_b, batch_b) = data.mixed(10, gens_a), batches.mixed(data, 10, gens_b)
        for key in data.KEYS:
            assert torch.equal(batch_a[key], batch_b[key]) and torch.equal(expert_a[key], expert_b[key]), key
    buffer = ViolationBuffer(2, 8, OBS_DIM, ACT_DIM, torch.device("cpu"))
    buffer.add(torch.randn(2, 12, OBS_DIM), torch.randn(2, 12, ACT_DIM), torch.randn(2, 12), 8)
    for got, want in zip(Batches.violation(buffer, 5, gens_b), buffer.sample(5, gens_a)):
        assert torch.equal(got, want)

    class OtherData(type(data)):
        def mixed(self, batch_size, generators):
            raise AssertionError("the subclass's sampler ran")

    other = OtherData.__new__(OtherData)
    other.__dict__.update(data.__dict__)
    _, compiled = pair("fdvl", "eager")
    with pytest.raises(AssertionError, match="subclass's sampler"):
        compiled.update(other)


def test_the_fused_graph_falls_back_where_an_agent_or_a_network_is_not_ours():
    """The fused graph restates the agent's advantage and weight methods and the value networks' forward: a subclass
    of either gets the agent's own sequence of calls."""
    from algorithms.deep.common import StackedValue

    class OtherIDVE(IDVE):
        def masked_weight(self, batch, dc):
            return super().masked_weight(batch, dc)

    class OtherValue(StackedValue):
        pass

    cfg = replace(IDVEConfig(), **SMALL_IDVE)
    assert not compile_update(OtherIDVE(cfg, OBS_DIM, ACT_DIM, [1], torch.device("cpu")), "eager").update.fused
    agent = IDVE(cfg, OBS_DIM, ACT_DIM, [1], torch.device("cpu"))
    agent.vc.__class__ = OtherValue
    assert not compile_update(agent, "eager").update.fused
    assert compile_update(IDVE(cfg, OBS_DIM, ACT_DIM, [1], torch.device("cpu")), "eager").update.fused
