"""Where a result came from: the code's commit, the machine, and paths relative to the repo.

Every benchmark record carries the same provenance, so that two records can be told apart
(or found comparable) by what made them:

- :func:`code_version`: the short commit of this checkout, ``+dirty`` where the code that
  decides results (``egac/``, ``conf/``, ``benchmarks/*.py``) differs from it. The result
  files the scripts write into ``benchmarks/`` are not code and do not count.
- :func:`machine_info`: CPU model, usable cores, torch threads, load average, library
  versions and the date, as flat record fields; :func:`machine_summary` is one line of
  text for a report's header.
- :func:`relative_path`: a path as written into a committed result file — relative to the
  repository root where it lies inside it, so records hold no path of one machine.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
"""The repository root (of an editable install; a wheel has no commit to report)."""
CODE_PATHS = ("egac", "conf", "benchmarks/*.py")
"""What decides a result: a change here makes a checkout ``+dirty``."""


def code_version(root: Path = ROOT) -> str | None:
    """``<short commit>`` or ``<short commit>+dirty``; None outside a git checkout."""
    def git(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                              text=True, timeout=30)

    try:
        rev = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--", *CODE_PATHS)
    except (OSError, subprocess.SubprocessError):
        return None
    if rev.returncode != 0 or not rev.stdout.strip():
        return None
    return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of ``/proc/cpuinfo`` (``vendor_id``, ``cpu family``,
    ``model``, ``model name`` ...); empty where there is none to read."""
    fields: dict[str, str] = {}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return fields
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break  # the first processor's block is enough
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; the platform's name elsewhere)."""
    return _cpuinfo().get("model name") or platform.processor() or platform.machine()


def cpu_vendor() -> str | None:
    """The CPU's ``vendor_id`` (``GenuineIntel``, ``AuthenticAMD``); None where
    ``/proc/cpuinfo`` has none (not Linux, or not x86)."""
    return _cpuinfo().get("vendor_id")


def cpu_kind() -> str:
    """What decides a CPU's float arithmetic and bf16 speed, in one string: vendor, family
    and model (``/proc/cpuinfo``), torch's CPU kernels and the bf16 matrix units, e.g.
    ``AuthenticAMD 25/17, torch AVX512 kernels, bf16 units avx512_bf16``. Virtual machines
    often name only ``AMD EPYC`` as the model, which says neither."""
    import torch

    fields = _cpuinfo()
    cpu = torch.cpu
    units = [name for name, has in (("amx", cpu._is_amx_tile_supported()),
                                    ("avx512_bf16", cpu._is_avx512_bf16_supported())) if has]
    where = (f"{fields.get('vendor_id') or platform.machine()} "
             f"{fields.get('cpu family', '?')}/{fields.get('model', '?')}")
    return (f"{where}, torch {torch.backends.cpu.get_cpu_capability()} kernels, "
            f"bf16 units {'+'.join(units) or 'none'}")


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask; all of them where unknown)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def machine_info() -> dict[str, Any]:
    """Flat record fields: ``cpu_model``, ``cpu_kind`` (:func:`cpu_kind`), ``cores``
    (usable), ``threads`` (torch's intra-op threads now), ``loadavg`` (1 min; None where
    unknown), ``torch``, ``gymnasium``, ``python`` and ``date`` (UTC, ISO 8601)."""
    import gymnasium
    import torch

    return {
        "cpu_model": cpu_model(),
        "cpu_kind": cpu_kind(),
        "cores": usable_cores(),
        "threads": torch.get_num_threads(),
        "loadavg": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "python": platform.python_version(),
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def machine_summary() -> str:
    """One line: CPU (:func:`cpu_kind` too), cores (usable), OS, Python, torch, and the
    CUDA device if any."""
    import torch

    info = machine_info()
    text = (f"{info['cpu_model']} ({info['cpu_kind']}), {os.cpu_count()} cores "
            f"({info['cores']} usable), "
            f"{platform.system()} {platform.release()}, Python {info['python']}, "
            f"torch {info['torch']}")
    if torch.cuda.is_available():
        text += f", CUDA {torch.cuda.get_device_name(0)}"
    return text


def relative_path(path: str | Path, root: Path = ROOT) -> str:
    """``path`` resolved and made relative to ``root`` (POSIX separators) where it lies
    inside it, else resolved: what a committed result file may hold. One path gives one
    string however it was spelled, so the strings can serve as keys."""
    p = Path(path).resolve()
    try:
        return p.relative_to(root.resolve()).as_posix()
    except ValueError:
        return p.as_posix()
