"""The result files committed under benchmarks/ hold no path of the machine that made them."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from egac.provenance import ROOT, relative_path

RESULT_SUFFIXES = (".json", ".csv", ".md")
# An absolute POSIX path (/dir/...) or a Windows one (C:\ or C:/) that starts a string or
# a word: "/work/main/runs", `C:\Users\...`; not "Eg-ac / DDPG", "steps/s" or a URL.
ABSOLUTE = re.compile(r"""(?:^|[\s"'`(=,\[])(?:/[\w.+-]+/|[A-Za-z]:[\\/])""")


def committed_results() -> list[Path]:
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "benchmarks"],
                         capture_output=True, text=True, check=True).stdout.split()
    return [ROOT / f for f in out if f.endswith(RESULT_SUFFIXES)]


def json_strings(tree: object) -> list[str]:
    if isinstance(tree, dict):
        return [s for k, v in tree.items() for s in [str(k), *json_strings(v)]]
    if isinstance(tree, list):
        return [s for v in tree for s in json_strings(v)]
    return [tree] if isinstance(tree, str) else []


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="not a git checkout")
def test_no_committed_result_file_holds_an_absolute_path() -> None:
    files = committed_results()
    assert any(f.suffix == ".json" for f in files)
    bad = []
    for f in files:
        text = f.read_text()
        strings = json_strings(json.loads(text)) if f.suffix == ".json" else text.splitlines()
        bad += [f"{f.relative_to(ROOT)}: {s[:120]}" for s in strings if ABSOLUTE.search(s)]
    assert not bad, "absolute paths (write provenance.relative_path instead):\n" + "\n".join(
        bad[:10])


def test_relative_path_is_relative_inside_the_repo_only(tmp_path: Path) -> None:
    assert relative_path(ROOT / "benchmarks" / ".." / "runs" / "x") == "runs/x"
    assert relative_path(tmp_path) == tmp_path.resolve().as_posix()
    assert ABSOLUTE.search('"/work/main/runs/a"') and ABSOLUTE.search(r"at C:\Users\me")
    assert not ABSOLUTE.search("Eg-ac / DDPG, 120 steps/s, https://arxiv.org/abs/1")


def test_the_machine_summary_names_the_cpu_kind_that_decides_its_numbers() -> None:
    # Three CPUs have run this project (RESULTS.md); a VM's model name ("AMD EPYC") alone
    # does not tell a Zen 1 from a Zen 4, nor whether bf16 products run in hardware.
    import torch

    from egac.algos.functional import native_bf16
    from egac.provenance import cpu_kind, cpu_vendor, machine_info, machine_summary

    kind = cpu_kind()
    assert f"torch {torch.backends.cpu.get_cpu_capability()} kernels" in kind
    assert kind.endswith("bf16 units none") != native_bf16("cpu")
    info = Path("/proc/cpuinfo")
    vendor = next((line.split(":", 1)[1].strip() for line in info.read_text().splitlines()
                   if line.startswith("vendor_id")), None) if info.exists() else None
    assert cpu_vendor() == vendor
    if vendor is not None:  # x86 Linux; elsewhere cpu_kind names the platform instead
        assert kind.startswith(vendor + " ")
    assert kind in machine_summary() and machine_info()["cpu_kind"] == kind
