"""Fixtures shared by the test modules."""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest
import torch

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def pytest_configure(config: pytest.Config) -> None:
    """Under pytest-xdist (``-n auto`` in pyproject.toml: one worker per core) each worker
    uses one torch thread, and the training runs it starts inherit ``OMP_NUM_THREADS=1``,
    so two workers on two cores do not oversubscribe them.
    """
    if os.environ.get("PYTEST_XDIST_WORKER"):
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        torch.set_num_threads(1)


def load_file(path: Path, name: str) -> ModuleType:
    """The script at ``path`` as a module (benchmarks/ and tests/reference/ are not
    packages), registered in ``sys.modules`` under ``name`` while it loads: dataclasses look
    their module up there."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[name]
    return module


def load_benchmark(name: str) -> ModuleType:
    """``benchmarks/<name>.py`` as a module named ``name``."""
    return load_file(BENCHMARKS / f"{name}.py", name)


@pytest.fixture(scope="module")
def one_thread() -> Iterator[None]:
    """One torch thread for a module's tests (``pytestmark = usefixtures("one_thread")``).

    Tiny networks: on a shared 2-core machine, intra-op threads only spin against each
    other (measured 8 ms vs 230 ms per update under load).
    """
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


CPU_KERNELS = torch.backends.cpu.get_cpu_capability()
"""Which of torch's CPU kernels run here: ``AVX512`` (the Sapphire Rapids Xeon the project
was built on), ``AVX2`` (an AMD EPYC of the Zen 1 generation, 2026-12-17) ... MKL's and
ATen's kernels for each block matrix products and reductions their own way, so the same
float32 arithmetic rounds differently from one to the other, and numbers recorded on
one are not the other's bit for bit."""

FIRST_KERNELS = "AVX512"
"""The kernels of the CPU on which the references were first recorded and the bit-for-bit
claims established."""

BIT_EQUAL_PATHS = CPU_KERNELS == FIRST_KERNELS
"""Where two code paths of the same arithmetic are bit for bit equal: a population of one
and its solo run (``baddbmm`` over a member axis of one against ``addmm``), the
hand-written gradients ``gᵀx`` and autograd's ``(xᵀg)ᵀ``. Both hold with the AVX-512
kernels; with the AVX2 ones each pair differs in the last bits of some products (measured
2026-12-17 on an AMD EPYC, Zen 1), so there the tests hold such pairs to rounding — the
tolerance a member inside a population of several is held to — and say so."""


def reference_file(path: Path) -> Path:
    """The reference recorded on CPUs with this machine's :data:`CPU_KERNELS`: ``path``
    itself for ``AVX512`` (where each was first recorded), ``<stem>.<kernels>.pt`` beside it
    for others (the same recording script on the same old commit, run on such a CPU); a
    missing one is an error that says how to record it."""
    if CPU_KERNELS == FIRST_KERNELS:
        return path
    other = path.with_name(f"{path.stem}.{CPU_KERNELS.lower()}{path.suffix}")
    if not other.exists():
        raise FileNotFoundError(
            f"{other.name}: no reference recorded on a CPU with torch's {CPU_KERNELS} kernels "
            f"(the numbers of {path.name} are the AVX512 kernels' and differ here in the last "
            "bits); record it on such a CPU with the tests/reference/record*.py script and on the "
            "commit that the reference's test module names")
    return other
