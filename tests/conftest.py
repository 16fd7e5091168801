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
