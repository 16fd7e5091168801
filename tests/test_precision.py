"""``algo.precision=bf16``: the update's matrix products in bfloat16, its state in float32.

With bf16 every network call inside the update runs under ``torch.autocast`` and hands
float32 outputs back (egac/algos/functional.py), so what the learner keeps — parameters,
targets, Adam's moments, the losses it reports — is float32, and each update is the fp32
update up to bfloat16 rounding of the products' inputs. fp32 itself is pinned bit for bit
by tests/test_reference.py and tests/test_functional.py.

Tolerance against fp32. bfloat16 keeps 8 significant bits, a relative rounding of at most
2⁻⁹ ≈ 2e-3 per product input; the products accumulate in float32 and the losses average
over the batch, so the roundings partly cancel. Measured over these four updates: the
losses of bf16 and fp32 differ by at most 1.4e-3 relative where they are of order one
(critic losses, SAC's entropy loss) and by at most 7e-4 absolute where they sit near zero
(actor losses, means of Q over the batch). The tests allow 1e-2 relative plus 2e-3
absolute: several times the measured gap, and still below what a product left in a
wrong dtype or a loss computed from an unconverted bf16 value would be off by on these
batches (tens of percent).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch
from test_functional import batch, make, run
from test_learning import assert_learned, train_and_compare
from torch._dynamo.backends.common import aot_autograd
from torch.utils._python_dispatch import TorchDispatchMode

from egac.algos.functional import autocast, in_precision, native_bf16, precision_warning
from egac.algos.guide import ARCConfig
from egac.checkpoint import load_checkpoint
from egac.compose import compose_config
from egac.config import ConfigError
from egac.trainer import Trainer, float_tensors

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py

PRODUCTS = (torch.ops.aten.mm.default, torch.ops.aten.addmm.default,
            torch.ops.aten.bmm.default)
"""What ``nn.Linear`` and its backward become: every matrix product of an update."""

ALGOS = [
    pytest.param("ddpg", {}, id="ddpg"),
    pytest.param("td3", {}, id="td3"),  # delay 2: updates with and without the actor step
    pytest.param("sac", {}, id="sac"),
    pytest.param("egac", {"arc": ARCConfig(eta_cap=0.5, cutoff_step=1000)}, id="egac-guided"),
]
STEPS = [100] * 4
RTOL, ATOL = 1e-2, 2e-3  # module doc


class ProductDtypes(TorchDispatchMode):
    """Records the dtypes of every matrix product's tensor operands while it is active."""

    def __init__(self) -> None:
        super().__init__()
        self.dtypes: list[tuple[torch.dtype, ...]] = []

    def __torch_dispatch__(self, func: Any, types: Any, args: Any = (),
                           kwargs: Any = None) -> Any:
        if func in PRODUCTS:
            self.dtypes.append(tuple(a.dtype for a in args if isinstance(a, torch.Tensor)))
        return func(*args, **(kwargs or {}))


def learner_state(learner: Any) -> list[tuple[str, torch.Tensor]]:
    """Every floating tensor of the learner's checkpoint state, by dotted name."""
    return float_tensors(learner.state_dict())


@pytest.mark.parametrize(("algo", "kw"), ALGOS)
def test_bf16_update_multiplies_in_bf16_and_keeps_its_state_in_float32(
        algo: str, kw: dict[str, Any]) -> None:
    fp32 = run(make(algo, False, **kw), STEPS)
    learner = make(algo, False, precision="bf16", **kw)
    with ProductDtypes() as seen:
        bf16 = run(learner, STEPS)
    # Forward and backward, online and target networks: no product left in float32.
    assert len(seen.dtypes) > 20
    assert {d for ds in seen.dtypes for d in ds} == {torch.bfloat16}
    # Master weights, targets, Adam's moments (and SAC's log α): float32.
    names = [name for name, _ in learner_state(learner)]
    assert any("exp_avg_sq" in n for n in names) and any("target" in n for n in names)
    for name, t in learner_state(learner):
        assert t.dtype == torch.float32, name
    differs = False
    for i, (a, b) in enumerate(zip(fp32, bf16, strict=True)):
        assert a.keys() == b.keys()
        for k in a:
            assert b[k].dtype == torch.float32 and b[k].shape == (), k
            torch.testing.assert_close(b[k], a[k], rtol=RTOL, atol=ATOL,
                                       msg=f"update {i}: {k}")
            differs |= not torch.equal(a[k], b[k])
    assert differs, "bf16 gave fp32's losses bit for bit: its products did not run in bf16"


@pytest.mark.parametrize(("algo", "kw"), ALGOS)
def test_the_graph_torch_compile_captures_keeps_the_bf16_products(
        algo: str, kw: dict[str, Any]) -> None:
    # The aten graph that AOTAutograd hands to inductor (forward and backward of every
    # loss, traced by torch.func inside the one graph): its products take bf16 operands.
    made = make(algo, False, precision="bf16", **kw)
    learner = getattr(made, "ddpg", made)  # Eg-ac's update is its DDPG's
    dtypes: list[torch.dtype] = []

    def record(gm: torch.fx.GraphModule, example_inputs: Any) -> Any:
        for node in gm.graph.nodes:
            if node.op == "call_function" and node.target in PRODUCTS:
                dtypes.extend(a.meta["val"].dtype for a in node.args
                              if isinstance(a, torch.fx.Node))
        return gm.forward

    update = torch.compile(learner._update, backend=aot_autograd(fw_compiler=record),
                           fullgraph=True, dynamic=False)
    for i in range(2):  # TD3: the critic-only graph, then the one with the actor step
        out = update(*learner.update_args(batch(i), 100))
        assert all(v.dtype == torch.float32 for v in out.values())
    assert len(dtypes) > 20 and set(dtypes) == {torch.bfloat16}


def test_compiled_bf16_update_matches_the_uncompiled_one() -> None:
    # Eg-ac with its guide on: DDPG's update with the actor loss through the blend.
    # Inductor fuses and reorders the bf16 work around the products (where eager rounds
    # every op's result to bf16, a fused kernel need not), so compiled and uncompiled bf16
    # agree to bf16 rounding, not to fp32's 1e-7.
    kw = {"arc": ARCConfig(eta_cap=0.5, cutoff_step=1000)}
    plain, compiled = make("egac", False, precision="bf16", **kw), make(
        "egac", True, precision="bf16", **kw)
    m_plain, m_compiled = run(plain, STEPS), run(compiled, STEPS)
    assert compiled.compile_seconds is not None, "the compiled update fell back to eager"
    for i, (a, b) in enumerate(zip(m_plain, m_compiled, strict=True)):
        for k in a:
            assert b[k].dtype == torch.float32
            torch.testing.assert_close(b[k], a[k], rtol=RTOL, atol=ATOL,
                                       msg=f"update {i}: {k}")
    for name, t in learner_state(compiled):
        assert t.dtype == torch.float32, name


def test_the_autocast_helper_is_bf16_inside_and_float32_outside() -> None:
    # The helper the population learner calls around its batched losses.
    layer = torch.nn.Linear(4, 3)
    x = torch.randn(2, 4)
    with autocast("bf16", torch.device("cpu")):
        assert layer(x).dtype == torch.bfloat16
    with autocast("fp32", "cpu"):
        assert layer(x).dtype == torch.float32
    mixed = in_precision(layer, "bf16", "cpu")
    out = mixed(x)
    assert out.dtype == torch.float32
    assert not torch.equal(out, layer(x))  # computed in bf16, then converted
    assert in_precision(layer, "fp32", "cpu") is layer  # fp32: the very same call
    with pytest.raises(ValueError, match="precision: must be one of fp32, bf16, got 'fp16'"):
        in_precision(layer, "fp16", "cpu")


def test_a_bad_precision_is_refused_in_one_line_naming_the_key() -> None:
    with pytest.raises(ConfigError) as err:
        compose_config(["+algo=egac", "algo.precision=fp16"])
    assert str(err.value) == "algo.precision: must be one of fp32, bf16, got 'fp16'"


TINY = ["+algo=ddpg", "device=cpu", "threads=1", "train.progress_bar=false",
        "train.log_interval=50", "train.checkpoint_interval=100", "train.final_eval_episodes=0",
        "env.max_episode_steps=40", "algo.actor_hidden=[32,32]", "algo.critic_state_hidden=[32]",
        "algo.critic_action_hidden=[32]", "algo.critic_joint_hidden=[32]",
        "algo.batch_size=32", "algo.learning_starts=64", "algo.buffer_size=1000",
        "algo.compile=false", "algo.precision=bf16"]


def _cpu_units(monkeypatch: pytest.MonkeyPatch, amx: bool, avx512_bf16: bool) -> None:
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)


@pytest.mark.parametrize(("amx", "avx512_bf16", "native"),
                         [(True, True, True), (True, False, True), (False, True, True),
                          (False, False, False)])
def test_bf16_counts_as_native_on_a_cpu_with_amx_or_avx512_bf16(
        monkeypatch: pytest.MonkeyPatch, amx: bool, avx512_bf16: bool, native: bool) -> None:
    _cpu_units(monkeypatch, amx, avx512_bf16)
    assert native_bf16("cpu") is native
    warning = precision_warning("bf16", "cpu")
    assert (warning is None) is native
    assert precision_warning("fp32", "cpu") is None  # fp32 is never the slow choice
    if warning is not None:
        # One line that says what is slow, why, that the run is still right, and what to set.
        assert "\n" not in warning
        for part in ("algo.precision=bf16", "no AMX or AVX-512 BF16", "emulated",
                     "the run is correct", "algo.precision=fp32"):
            assert part in warning, part


def test_a_bf16_run_on_a_cpu_without_bf16_units_warns_and_still_trains(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
        tmp_path: Path) -> None:
    _cpu_units(monkeypatch, amx=False, avx512_bf16=False)
    with caplog.at_level("WARNING", logger="egac.trainer"):
        result = Trainer(compose_config([*TINY, "train.total_steps=80"]), tmp_path / "a").train()
    assert [r.getMessage() for r in caplog.records] == [precision_warning("bf16", "cpu")]
    assert result.last_checkpoint is not None and result.last_checkpoint.exists()
    caplog.clear()
    _cpu_units(monkeypatch, amx=True, avx512_bf16=False)
    with caplog.at_level("WARNING", logger="egac.trainer"):
        Trainer(compose_config([*TINY, "train.total_steps=80"]), tmp_path / "b").train()
    assert caplog.records == []


def test_a_bf16_population_on_a_cpu_without_bf16_units_warns_once_and_trains(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
        tmp_path: Path) -> None:
    from egac.population.trainer import train_population
    _cpu_units(monkeypatch, amx=False, avx512_bf16=False)
    cfgs = [compose_config([*TINY, "train.total_steps=80", f"seed={s}"]) for s in (0, 1)]
    with caplog.at_level("WARNING", logger="egac.population"):
        results = train_population(cfgs, [tmp_path / "m0", tmp_path / "m1"])
    assert [r.getMessage() for r in caplog.records
            if r.name.startswith("egac.population")] == [precision_warning("bf16", "cpu")]
    assert all(r.last_checkpoint is not None and r.last_checkpoint.exists() for r in results)


def test_a_bf16_checkpoint_records_its_precision_and_resumes_exactly(tmp_path: Path) -> None:
    full = Trainer(compose_config([*TINY, "train.total_steps=200"]), tmp_path / "a").train()
    mid = tmp_path / "a" / "checkpoints" / "step_000000100.pt"
    assert load_checkpoint(mid)["config"]["algo"]["precision"] == "bf16"
    resumed = Trainer(compose_config([*TINY, "train.total_steps=200", f"resume={mid}"]),
                      tmp_path / "b").train()
    end_a = dict(float_tensors(load_checkpoint(full.last_checkpoint)["state"]["learner"]))
    end_b = dict(float_tensors(load_checkpoint(resumed.last_checkpoint)["state"]["learner"]))
    assert end_a.keys() == end_b.keys()
    for k, v in end_a.items():
        assert v.dtype == torch.float32 and torch.equal(v, end_b[k]), k


def test_bf16_ddpg_learns_to_reach_the_drifting_target(tmp_path: Path) -> None:
    # tests/test_learning.py's DDPG run and bar, in bf16. Measured at seed 0: success 0.86
    # and final error 4.9 cm (fp32: 0.89, 4.9 cm; random: 0.11, 31 cm); 2000 steps reached
    # 0.53, too close to the bar. Uncompiled, as there: eager bf16 is no faster than fp32,
    # but the arithmetic is the compiled update's to bf16 rounding (tests above).
    trained, random = train_and_compare("ddpg", tmp_path, "seed=0", "train.total_steps=3000",
                                        "algo.compile=false", "algo.precision=bf16")
    assert_learned(trained, random)


def test_the_training_benchmark_times_bf16_beside_fp32(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    from conftest import load_benchmark
    from test_bench_train import TINY as BENCH_TINY

    bench = load_benchmark("bench_train")
    records = bench.main(["--libraries", "egac", "--algos", "ddpg", "--variants", "sb3net",
                          "--precision", "fp32,bf16", "--no-isolate", *BENCH_TINY])
    assert [(r["precision"], r.get("error")) for r in records] == [("fp32", None),
                                                                   ("bf16", None)]
    assert all(r["update_call_ms"] > 0 and r["gemm_gflops"] > 0 for r in records)
    table = capsys.readouterr().out
    assert " fp32 " in table and " bf16 " in table
