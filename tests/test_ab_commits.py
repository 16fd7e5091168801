"""benchmarks/ab_commits.py: the same seeds trained by two commits' code, compared."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from conftest import BENCHMARKS

ROOT = BENCHMARKS.parent
TINY = ("device=cpu train.log_interval=50 train.checkpoint_interval=0 "
        "env.max_episode_steps=40 env.num_envs=2 algo.actor_hidden=[32,32] "
        "algo.critic_state_hidden=[32] algo.critic_action_hidden=[32] "
        "algo.critic_joint_hidden=[32] algo.batch_size=32 algo.learning_starts=64 "
        "algo.buffer_size=1000 algo.compile=false train.final_eval_episodes=4")

pytestmark = pytest.mark.skipif(not (ROOT / ".git").exists(), reason="not a git checkout")


@pytest.fixture(scope="module")
def repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clone of this repository's HEAD with one commit on top that changes DDPG's
    learning (γ 0.99 -> 0.9 in its config group)."""
    clone = tmp_path_factory.mktemp("ab") / "repo"
    subprocess.run(["git", "clone", "--quiet", "--shared", str(ROOT), str(clone)], check=True)
    conf = clone / "conf" / "algo" / "ddpg.yaml"
    conf.write_text(conf.read_text() + "gamma: 0.9\n")
    subprocess.run(["git", "-C", str(clone), "-c", "user.name=t", "-c", "user.email=t@t",
                    "commit", "--quiet", "-am", "gamma 0.9"], check=True)
    return clone


def ab(repo: Path, out: Path, before: str, after: str, launcher: str) -> dict:
    cmd = [sys.executable, str(BENCHMARKS / "ab_commits.py"), "--repo", str(repo),
           "--before", before, "--after", after, "--algo", "ddpg", "--seeds", "2",
           "--steps", "240", "--launcher", launcher, "--overrides", TINY,
           "--out", str(out), "--json", str(out / "ab.json")]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "same episodes:" in done.stdout
    return json.loads((out / "ab.json").read_text())


def test_one_commit_against_itself_trains_the_same_episodes(repo: Path, tmp_path: Path
                                                            ) -> None:
    rec = ab(repo, tmp_path / "ab", "HEAD~1", "HEAD~1", "population")
    assert rec["before"] == rec["after"]
    paired = rec["comparison"]["paired"]
    assert [q["seed"] for q in paired] == [0, 1]
    assert all(q["parts_at_step"] is None and q["final_state"]["differing"] == 0
               for q in paired)
    assert all(len(pd.read_csv(tmp_path / "ab" / side / f"seed={s}" / "episodes.csv")) > 5
               for side in ("before", "after") for s in (0, 1))
    assert rec["comparison"]["ratio"]["ddpg"]["final_return"]["ratio"] == pytest.approx(1.0)
    assert set(rec["wall_s"]) == {"before", "after"}
    # The checkouts are gone; the git repository forgot them.
    assert not (tmp_path / "ab" / "checkouts").exists()
    listed = subprocess.run(["git", "-C", str(repo), "worktree", "list"], capture_output=True,
                            text=True, check=True).stdout
    assert len(listed.splitlines()) == 1
    # Analysed again with another threshold, without training: the same runs.
    again = subprocess.run([sys.executable, str(BENCHMARKS / "ab_commits.py"),
                            "--analyse-only", "--out", str(tmp_path / "ab"), "--threshold",
                            "-60", "--json", str(tmp_path / "again.json")],
                           capture_output=True, text=True, cwd=ROOT)
    assert again.returncode == 0, again.stderr[-3000:]
    rec2 = json.loads((tmp_path / "again.json").read_text())
    assert rec2["threshold"] == -60 and rec2["comparison"]["paired"] == paired
    assert (rec2["before"], rec2["wall_s"]) == (rec["before"], rec["wall_s"])
    assert ([r["steps"] for r in rec2["comparison"]["per_run"]]
            != [r["steps"] for r in rec["comparison"]["per_run"]])


def test_each_side_trains_with_its_own_commits_code(repo: Path, tmp_path: Path) -> None:
    rec = ab(repo, tmp_path / "ab", "HEAD~1", "HEAD", "solo")
    assert rec["before"] != rec["after"]
    # γ changed: the critic's targets differ from the first update on, so every seed's
    # episodes part once the learned actor acts (the first episodes are warm-up noise).
    parts = [q["parts_at_step"] for q in rec["comparison"]["paired"]]
    assert len(parts) == 2 and all(p is not None for p in parts), rec["comparison"]["paired"]
    runs = {(r["algo"], r["seed"]) for r in rec["comparison"]["per_run"]}
    assert runs == {(side, s) for side in ("before", "after") for s in (0, 1)}


@pytest.mark.parametrize("refs", [("no-such-ref", "HEAD"), ("HEAD", "no-such-ref")])
def test_a_commit_that_is_not_there_is_refused_naming_it(refs: tuple[str, str], repo: Path,
                                                          tmp_path: Path) -> None:
    before, after = refs
    done = subprocess.run([sys.executable, str(BENCHMARKS / "ab_commits.py"), "--repo",
                           str(repo), "--before", before, "--after", after,
                           "--out", str(tmp_path / "ab")], capture_output=True, text=True)
    assert done.returncode != 0
    assert "'no-such-ref': not a commit of" in done.stderr
    # The checkout made for the good commit is gone again.
    listed = subprocess.run(["git", "-C", str(repo), "worktree", "list"], capture_output=True,
                            text=True, check=True).stdout
    assert len(listed.splitlines()) == 1 and not (tmp_path / "ab" / "checkouts").exists()
