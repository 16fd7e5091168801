"""The learners compute what they computed before the single-update rewrite.

``tests/reference/reference_ec05839.pt`` holds numbers recorded from the learners of
commit ec05839 (autograd + ``torch.optim.Adam``, ``algo.compile=false``) by
``tests/reference/record.py``: update metrics and learner states after six updates, the
actions of a sequence of ``act`` calls, and a short training run's episode returns and
final parameters. The same config and seed must give the same numbers, to floating-point
rounding, through the uncompiled and the compiled update alike.

Those numbers are the Xeon's (the CPU they were recorded on); on an AMD CPU the same
script on the same commit wrote ``reference_ec05839.amd.pt`` (2026-12-17, EPYC Zen 1; a
Zen 4 reproduces it), which :func:`conftest.reference_file` picks there.
"""

from __future__ import annotations

import io
from pathlib import Path

import conftest
import pytest
import torch
from conftest import CPU_NUMERICS, load_file, reference_file

HERE = Path(__file__).resolve().parent / "reference"
pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


rec = load_file(HERE / "record.py", "reference_record")
REF = torch.load(reference_file(HERE / "reference_ec05839.pt"), weights_only=True)
ALGOS = sorted(REF)


def close(actual: torch.Tensor, expected: torch.Tensor, what: str, tol: float) -> None:
    torch.testing.assert_close(actual, expected, rtol=tol, atol=tol, msg=what)


@pytest.mark.parametrize("compiled", [False, True], ids=["uncompiled", "compiled"])
@pytest.mark.parametrize("algo", ALGOS)
def test_updates_match_the_recorded_ones(algo: str, compiled: bool,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(rec.NETS, "compile", compiled)
    got = rec.record_updates(algo)
    ref = REF[algo]["updates"]
    for i, (g, r) in enumerate(zip(got["metrics"], ref["metrics"], strict=True)):
        assert g.keys() == r.keys()
        for k in r:
            close(g[k], r[k], f"update {i}: {k}", 1e-5)
    assert got["state"].keys() == ref["state"].keys()
    for k, v in ref["state"].items():
        close(got["state"][k], v, k, 1e-5)


@pytest.mark.parametrize("algo", ALGOS)
def test_actions_match_the_recorded_ones(algo: str) -> None:
    # Exact: acting draws from the learner's generators in a fixed order, no arithmetic
    # that compiling or a rewrite of the update could reorder.
    for i, (g, r) in enumerate(zip(rec.record_acts(algo), REF[algo]["acts"], strict=True)):
        assert torch.equal(g, r), f"act call {i}"


TRAIN_TOL = {"intel-avx512": (1e-4, 5e-3), "amd": (1e-3, 3e-2)}
"""(episode-return tolerance, parameter tolerance) of the training run, by the numerics the
reference was recorded with (:func:`conftest.reference_file`). Over the run's 400 updates
Adam turns per-update rounding (1e-7) into up to ~lr per step where a gradient is itself
rounding noise. Measured on the Xeon: the rewrite within 1.5e-3 of the recorded
parameters (the old implementation's own compiled update was 1.1e-2 away from its eager
one on this run); on the AMD CPUs (EPYC Zen 1, 2026-12-17; Zen 4, 2026-12-20), whose
kernels round the rewrite's products and the old ones' apart more often: returns within
3.7e-4 relative, parameters within 1.7e-2."""


@pytest.mark.parametrize("algo", ALGOS)
def test_a_short_training_run_matches_the_recorded_one(algo: str) -> None:
    got, ref = rec.record_train(algo), REF[algo]["train"]
    returns_tol, param_tol = TRAIN_TOL[CPU_NUMERICS]  # one per reference_file's numerics
    assert torch.equal(got["episode_length"], ref["episode_length"])
    close(got["episode_return"], ref["episode_return"], "episode returns", returns_tol)
    for k, v in ref["state"].items():
        torch.testing.assert_close(got["state"][k], v, rtol=0, atol=param_tol, msg=k)


CHECKPOINTS = torch.load(HERE / "learners_ec05839.pt", weights_only=True)


@pytest.mark.parametrize("algo", ALGOS)
def test_checkpoints_of_the_old_learners_load_and_continue(algo: str) -> None:
    # Written with torch.optim.Adam state dicts (tests/reference/record_checkpoints.py).
    old = CHECKPOINTS[algo]
    learner = rec.make(algo)
    learner.load_state_dict(torch.load(io.BytesIO(old["checkpoint"].numpy().tobytes()),
                                       weights_only=True))
    torch.manual_seed(7)
    steps = rec.CASES[algo][3][3:]
    for i, (s, expected) in enumerate(zip(steps, old["continued"], strict=True)):
        got = learner.update(rec.batch(10 + i), s)
        for k in expected:
            close(got[k], expected[k], f"update {i}: {k}", 1e-5)
    state = rec.learner_state(learner)
    for k, v in old["final"].items():
        close(state[k], v, k, 1e-5)


@pytest.mark.parametrize("numerics", sorted(set(conftest.NUMERICS.values())))
@pytest.mark.parametrize("name", ["reference_ec05839.pt", "egac_6d4fc21.pt"])
def test_every_kind_of_cpu_listed_has_its_references(name: str, numerics: str,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    # A CPU kind added to NUMERICS without its recordings would fail only on such a CPU.
    monkeypatch.setattr(conftest, "CPU_NUMERICS", numerics)
    assert reference_file(HERE / name).is_file()
    assert torch.load(reference_file(HERE / name), weights_only=True)


def test_a_cpu_not_measured_yet_is_told_how_to_record_its_references(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(conftest, "CPU_NUMERICS", None)
    monkeypatch.setattr(conftest, "CPU", "HygonGenuine AVX2")
    with pytest.raises(FileNotFoundError, match="HygonGenuine AVX2.*record.*NUMERICS"):
        reference_file(HERE / "reference_ec05839.pt")
