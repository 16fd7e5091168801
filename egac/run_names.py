"""Sweep run-directory names that fit the filesystem.

A multirun names each run's directory from its overrides (``hydra.sweep.subdir`` in
conf/config.yaml: ``algo.arc.eta_cap=0.1,seed=3``), so that TensorBoard's run names read
as the sweep's settings. A sweep with many overrides (a study's tiny networks, a dozen
keys) makes names past the 255 bytes a file name may have on Linux and macOS file
systems, and every run then failed at its first file with ``OSError: [Errno 36] File name
too long``. :func:`run_dirname` keeps a name that fits as it is and shortens one that
does not to its first bytes and a hash of the whole name, so that two runs never share a
directory; the full overrides stay in the run's ``.hydra/overrides.yaml`` and
``hydra.yaml`` (``override_dirname``), which is what ``egac.analysis`` reads.

Importing egac registers it as the OmegaConf resolver ``egac.run_dirname``.
"""

from __future__ import annotations

import hashlib

NAME_MAX = 255
"""Bytes in one path component: ext4, XFS, btrfs, tmpfs, APFS (``NAME_MAX``)."""
HASH_CHARS = 16


def run_dirname(name: str, limit: int = NAME_MAX) -> str:
    """``name`` where its UTF-8 encoding fits in ``limit`` bytes; else its longest prefix
    that leaves room for ``"~"`` and the first 16 hex digits of its SHA-256, with both."""
    encoded = name.encode()
    if len(encoded) <= limit:
        return name
    digest = hashlib.sha256(encoded).hexdigest()[:HASH_CHARS]
    # Cut at a character boundary: a multi-byte character is dropped whole.
    head = encoded[: limit - HASH_CHARS - 1].decode(errors="ignore")
    return f"{head}~{digest}"


def register_resolvers() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("egac.run_dirname"):
        OmegaConf.register_new_resolver("egac.run_dirname", lambda name: run_dirname(str(name)))
