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

from egac.provenance import cpu_vendor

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


CPU = f"{cpu_vendor() or 'unknown'} {torch.backends.cpu.get_cpu_capability()}"
"""This machine: its vendor and torch's CPU kernels (``get_cpu_capability``), e.g.
``GenuineIntel AVX512``."""

NUMERICS: dict[str, str] = {
    # The Sapphire Rapids Xeon the project was built on: the first recordings.
    "GenuineIntel AVX512": "intel-avx512",
    # AMD EPYC Zen 1 (AVX2 only, 2026-12-17), where the *.amd.pt references were recorded.
    "AuthenticAMD AVX2": "amd",
    # AMD EPYC Zen 4 (AVX-512 with BF16, no AMX, 2026-12-20): with torch's AVX512 kernels
    # it gives Zen 1's numbers, not the Xeon's — every bit-for-bit test passes against
    # the *.amd.pt references and none against the Xeon's (29 failed).
    "AuthenticAMD AVX512": "amd",
}
"""Which recorded numbers each kind of CPU measured so far reproduces bit for bit. The same
float32 arithmetic rounds differently from one kind to the other because the matrix
products and reductions are blocked differently. The AMD machines agree with each other
whichever of torch's own kernels run (AVX2 on Zen 1, AVX512 on Zen 4), which points at
MKL, which picks its code path by vendor as well as by instruction set, for the difference
from the Xeon."""

CPU_NUMERICS = NUMERICS.get(CPU)
"""This machine's entry of :data:`NUMERICS`; ``None`` on a kind of CPU not measured yet."""

FIRST_NUMERICS = "intel-avx512"
"""The numerics of the CPU on which the references were first recorded and the bit-for-bit
claims established."""

BIT_EQUAL_PATHS = CPU_NUMERICS == FIRST_NUMERICS
"""Where two code paths of the same arithmetic are bit for bit equal: a population of one
and its solo run (``baddbmm`` over a member axis of one against ``addmm``), the
hand-written gradients ``gᵀx`` and autograd's ``(xᵀg)ᵀ``. Both hold on the Xeon; on the
AMD CPUs each pair differs in the last bits of some products (measured 2026-12-17 on Zen 1
and 2026-12-20 on Zen 4), so there, and on any CPU not measured yet, the tests hold such
pairs to rounding — the tolerance a member inside a population of several is held to —
and say so."""


def reference_file(path: Path) -> Path:
    """The reference recorded on a CPU with this machine's :data:`CPU_NUMERICS`: ``path``
    itself for the Xeon's (where each was first recorded), ``<stem>.<numerics>.pt`` beside
    it for others (the same recording script on the same old commit, run on such a CPU); a
    CPU not in :data:`NUMERICS` or a missing file is an error that says how to record one."""
    if CPU_NUMERICS == FIRST_NUMERICS:
        return path
    if CPU_NUMERICS is None:
        raise FileNotFoundError(
            f"no reference for {path.name} on this CPU ({CPU}): tests/conftest.py's NUMERICS "
            f"does not know whether it reproduces the numbers of one it lists. Run the "
            f"tests/reference/record*.py script on the commit that the reference's test "
            f"module names, compare with the references there and add the CPU to NUMERICS "
            f"(a new entry and <stem>.<entry>{path.suffix} where none match)")
    other = path.with_name(f"{path.stem}.{CPU_NUMERICS}{path.suffix}")
    if not other.exists():
        raise FileNotFoundError(
            f"{other.name}: no reference recorded on a CPU with the {CPU_NUMERICS!r} numerics "
            f"({CPU}; the numbers of {path.name} are the Xeon's and differ here in the last "
            "bits); record it on such a CPU with the tests/reference/record*.py script and on "
            "the commit that the reference's test module names")
    return other
