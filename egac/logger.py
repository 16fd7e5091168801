"""Run logging: TensorBoard scalars with Stable-Baselines3 names, hparams, an episode table.

One run writes into one directory (Hydra's run dir):

- ``events.out.tfevents.*``: scalars named as SB3 names them (``rollout/ep_rew_mean``,
  ``rollout/ep_len_mean``, ``rollout/success_rate``, ``train/critic_loss``,
  ``train/actor_loss``, ``train/ent_coef``, ``time/fps``, ``time/episodes``), plus what the
  learner reports (``guide/eta_mean``), and the run's hyper-parameters for the HPARAMS tab;
- ``episodes.csv``: one row per finished episode (``step, episode, env, return, length,
  success, wall_time``), for pandas.

The events sit directly in the run dir, not in a sub-run, so a sweep's TensorBoard run
names are its directory names (``algo.arc.eta_cap=0.1,seed=3``). The hparams go in as a
session-start record only, without an experiment summary: TensorBoard then builds the
HPARAMS table from all runs' hparams together, so sweeps mixing learners (whose keys
differ) still line up. (With a per-run experiment summary TensorBoard shows the columns of
whichever run it reads first.)

Episode statistics arrive as device tensors every env step; they are staged on the device
and only read back at :meth:`flush`, so logging adds no host sync to the env loop.
"""

from __future__ import annotations

import csv
import logging
import time
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from torch.utils.tensorboard import SummaryWriter
from torch.utils.tensorboard.summary import hparams as hparams_summary

log = logging.getLogger(__name__)

EPISODE_COLUMNS = ("step", "episode", "env", "return", "length", "success", "wall_time")
HPARAM_METRICS = ("rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/success_rate",
                  "train/critic_loss", "time/episodes")
"""Scalars the HPARAMS tab shows beside each run's hyper-parameters (their last value)."""


def flatten_hparams(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested config → ``{"algo.lr_actor": 0.001, ...}`` of TensorBoard-storable values.

    Lists become their string form and ``None`` becomes ``"null"``: the HPARAMS tab takes
    only numbers, strings and booleans.
    """
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_hparams(value, f"{name}."))
        elif value is None:
            out[name] = "null"
        elif isinstance(value, bool | int | float | str):
            out[name] = value
        else:
            out[name] = str(value)
    return out


class Logger:
    """TensorBoard and ``episodes.csv`` for one run directory.

    Args:
        run_dir: the run's directory (created if needed).
        num_envs: environments stepped together (rows staged per step).
        hparams: flat ``{name: value}`` for the HPARAMS tab (see :func:`flatten_hparams`).
        stats_window: the ``rollout/*`` means run over this many latest episodes.
        resume_step: continuing a run at this step: an ``episodes.csv`` already there is kept
            up to this step and appended to, and TensorBoard hides the old events after it.
            ``None`` for a fresh run, which refuses a directory holding an ``episodes.csv``.
    """

    def __init__(
        self,
        run_dir: str | Path,
        num_envs: int,
        hparams: Mapping[str, Any] | None = None,
        stats_window: int = 100,
        resume_step: int | None = None,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.num_envs = num_envs
        self.episodes_path = self.run_dir / "episodes.csv"
        if resume_step is None:
            # "x": never overwrite the episodes of an earlier run in this directory.
            try:
                self._csv_file = self.episodes_path.open("x", newline="")
            except FileExistsError:
                raise FileExistsError(
                    f"{self.episodes_path} already exists: this directory holds another "
                    "run's results. Choose a new hydra.run.dir, or continue that run with "
                    "resume=<its checkpoint>"
                ) from None
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(EPISODE_COLUMNS)
        else:
            self._truncate_csv_after(resume_step)
            self._csv_file = self.episodes_path.open("a", newline="")
            self._csv = csv.writer(self._csv_file)
        # purge_step hides events the stopped run wrote after the step it is resumed from
        # (the resumed run writes them again); the events up to that step stay.
        purge = None if resume_step is None else resume_step + 1
        self.writer = SummaryWriter(str(self.run_dir), purge_step=purge)
        if hparams:
            _, ssi, sei = hparams_summary(dict(hparams), dict.fromkeys(HPARAM_METRICS, 0.0))
            self.writer.file_writer.add_summary(ssi)
            self.writer.file_writer.add_summary(sei)

        self.window: deque[tuple[float, float, float]] = deque(maxlen=stats_window)
        self.episodes = 0
        self.wall_offset = 0.0
        self._t0 = time.perf_counter()
        self._steps: list[int] = []
        self._walls: list[float] = []
        self._staged: list[Tensor] = []

    def _truncate_csv_after(self, step: int) -> None:
        """Keep the rows up to ``step`` of an existing table (the resumed run rewrites the
        rest); a missing table is started with its header."""
        if not self.episodes_path.exists():
            with self.episodes_path.open("x", newline="") as f:
                csv.writer(f).writerow(EPISODE_COLUMNS)
            return
        with self.episodes_path.open(newline="") as f:  # the bytes' own line ends
            text = f.read()
        torn = bool(text) and not text.endswith("\n")
        if torn:
            # A kill mid-write leaves a partial last row; appending to it would glue the
            # resumed run's first row onto it. Its episode ended after the checkpoint (rows
            # up to a checkpoint are flushed before it is written), so it is written again.
            log.warning("%s: dropping a partial last row (%r), left by a run stopped "
                        "mid-write", self.episodes_path, text[text.rfind("\n") + 1:])
            text = text[:text.rfind("\n") + 1]
        rows = list(csv.reader(text.splitlines()))
        if not rows:  # killed before the header reached the disk
            rows = [list(EPISODE_COLUMNS)]
        kept = [rows[0], *(r for r in rows[1:] if r and int(r[0]) <= step)]
        if len(kept) == len(rows) and not torn:
            return
        tmp = self.episodes_path.with_name(f".{self.episodes_path.name}.tmp")
        with tmp.open("w", newline="") as f:
            csv.writer(f).writerows(kept)
        tmp.replace(self.episodes_path)

    # ------------------------------------------------------------------ episodes
    @property
    def wall_time(self) -> float:
        """Seconds of training so far, continued across resumes."""
        return self.wall_offset + time.perf_counter() - self._t0

    def stage_episodes(self, step: int, done: Tensor, ret: Tensor, length: Tensor,
                       success: Tensor) -> None:
        """Stage one env step's episode ends, ``(num_envs,)`` each; no host sync.

        ``ret``, ``length`` and ``success`` are read only where ``done``.
        """
        self._staged.append(torch.stack((done.float(), ret.float(), length.float(),
                                         success.float())))
        self._steps.append(step)
        self._walls.append(self.wall_time)

    def flush_episodes(self) -> int:
        """Read the staged steps back (one sync), append their episodes to the table and the
        stats window; returns how many episodes ended."""
        if not self._staged:
            return 0
        staged = torch.stack(self._staged).cpu()  # (steps, 4, num_envs)
        steps, walls = self._steps, self._walls
        self._staged, self._steps, self._walls = [], [], []
        rows_i, envs = staged[:, 0].nonzero(as_tuple=True)
        ended = 0
        for i, e in zip(rows_i.tolist(), envs.tolist(), strict=True):
            _, ret, length, success = staged[i, :, e].tolist()
            self._csv.writerow((steps[i], self.episodes, e, repr(ret), int(length),
                                int(success), f"{walls[i]:.3f}"))
            self.window.append((ret, length, success))
            self.episodes += 1
            ended += 1
        return ended

    def rollout_stats(self) -> dict[str, float]:
        """SB3's ``rollout/*`` means over the stats window (empty before the first episode)."""
        if not self.window:
            return {}
        rets, lens, succ = zip(*self.window, strict=True)
        n = len(self.window)
        return {
            "rollout/ep_rew_mean": sum(rets) / n,
            "rollout/ep_len_mean": sum(lens) / n,
            "rollout/success_rate": sum(succ) / n,
        }

    # ------------------------------------------------------------------ scalars
    def log_scalars(self, step: int, scalars: Mapping[str, float]) -> None:
        for tag, value in scalars.items():
            self.writer.add_scalar(tag, value, step)

    def flush(self) -> None:
        """Write the episode table and the events to disk."""
        self.flush_episodes()
        self._csv_file.flush()
        self.writer.flush()

    def close(self) -> None:
        self.flush()
        self._csv_file.close()
        self.writer.close()

    # ------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        """The stats window, episode count and wall clock, for an exact resume of the
        ``rollout/*`` curves (staged episodes must be flushed first)."""
        assert not self._staged, "flush_episodes() before state_dict()"
        return {
            "window": [list(x) for x in self.window],
            "stats_window": self.window.maxlen,
            "episodes": self.episodes,
            "wall_time": self.wall_time,
        }

    def load_state_dict(self, sd: Mapping[str, Any]) -> None:
        self.window.clear()
        self.window.extend(tuple(x) for x in sd["window"])
        self.episodes = int(sd["episodes"])
        self.wall_offset = float(sd["wall_time"])
        self._t0 = time.perf_counter()
