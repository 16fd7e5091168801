from __future__ import annotations

import io
from dataclasses import fields

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from egac.buffer import Batch, ReplayBuffer

OBS, ACT = 4, 3


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def step(ids: list[int] | torch.Tensor) -> tuple[torch.Tensor, ...]:
    """A batched step whose every field encodes the transition id, to check rows stay whole."""
    i = torch.as_tensor(ids, dtype=torch.float32)
    n = i.shape[0]
    return (
        i[:, None].expand(n, OBS).clone(),
        i[:, None].expand(n, ACT) / 1000.0,
        -i,
        i[:, None].expand(n, OBS) + 0.5,
        i.long() % 2 == 1,
    )


def stored_ids(buf: ReplayBuffer) -> list[int]:
    return buf.obs[:, 0].long().tolist()


def test_wraparound_writes_past_the_end_to_row_zero_in_order() -> None:
    buf = ReplayBuffer(5, OBS, ACT)
    buf.add(*step([0, 1, 2]))
    assert (buf.pos, buf.size) == (3, 3)
    buf.add(*step([3, 4, 5, 6]))  # two rows fit before the end, two wrap around
    assert stored_ids(buf) == [5, 6, 2, 3, 4]
    assert (buf.pos, buf.size) == (2, 5)
    buf.add(*step([7, 8, 9, 10, 11]))  # a batch of exactly `capacity` rows
    assert stored_ids(buf) == [10, 11, 7, 8, 9]
    assert (buf.pos, buf.size) == (2, 5)


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(1, 12),
    sizes=st.lists(st.integers(0, 12), min_size=1, max_size=8),
)
def test_vectorised_add_equals_row_by_row_add(capacity: int, sizes: list[int]) -> None:
    batched = ReplayBuffer(capacity, OBS, ACT)
    rowwise = ReplayBuffer(capacity, OBS, ACT)
    next_id = 0
    for n in (min(s, capacity) for s in sizes):
        ids = list(range(next_id, next_id + n))
        next_id += n
        batched.add(*step(ids))
        for i in ids:
            rowwise.add(*step([i]))
    assert (batched.pos, batched.size) == (rowwise.pos, rowwise.size)
    assert batched.size == min(next_id, capacity)
    for name in ("obs", "action", "reward", "next_obs", "terminated"):
        assert torch.equal(getattr(batched, name), getattr(rowwise, name)), name


def test_sample_draws_only_filled_rows_and_keeps_rows_whole() -> None:
    buf = ReplayBuffer(100, OBS, ACT, seed=1)
    buf.add(*step(list(range(1, 8))))  # ids from 1: an empty row would read as id 0
    draws = [buf.sample(7) for _ in range(700)]
    b = Batch(*(torch.cat([getattr(d, f.name) for d in draws]) for f in fields(Batch)))
    ids = b.obs[:, 0]
    assert set(ids.long().tolist()) == set(range(1, 8))  # every filled row, nothing else
    assert torch.equal(b.reward, -ids)
    assert torch.equal(b.next_obs[:, 0], ids + 0.5)
    assert torch.allclose(b.action[:, 0], ids / 1000.0)
    assert b.terminated.dtype == torch.float32
    assert torch.equal(b.terminated, (ids.long() % 2).float())
    counts = torch.bincount(ids.long() - 1, minlength=7).float()
    assert counts.min() > 0.8 * 700  # uniform: each row about 700 times


def test_sampling_is_reproducible_from_the_seed() -> None:
    def draws(seed: int) -> torch.Tensor:
        buf = ReplayBuffer(50, OBS, ACT, seed=seed)
        buf.add(*step(list(range(50))))
        return torch.cat([buf.sample(20).obs[:, 0] for _ in range(3)])

    assert torch.equal(draws(3), draws(3))
    assert not torch.equal(draws(3), draws(4))


@pytest.mark.parametrize("filled_only", [True, False])
def test_state_dict_round_trip_resumes_contents_counters_and_sampling(filled_only: bool) -> None:
    buf = ReplayBuffer(10, OBS, ACT, seed=5)
    buf.add(*step([0, 1, 2, 3]))
    buf.sample(3)  # advance the generator
    f = io.BytesIO()
    torch.save(buf.state_dict(filled_only=filled_only), f)
    f.seek(0)
    sd = torch.load(f)
    assert sd["obs"].shape[0] == (4 if filled_only else 10)

    restored = ReplayBuffer(10, OBS, ACT, seed=99)
    restored.load_state_dict(sd)
    assert (restored.pos, restored.size) == (buf.pos, buf.size)
    assert torch.equal(restored.sample(4).obs, buf.sample(4).obs)
    for b in (buf, restored):
        b.add(*step(list(range(4, 12))))  # wraps around
    assert stored_ids(restored) == stored_ids(buf) == [10, 11, 2, 3, 4, 5, 6, 7, 8, 9]


def test_filled_only_state_dict_serialises_only_the_filled_rows() -> None:
    buf = ReplayBuffer(10_000, OBS, ACT)
    buf.add(*step(list(range(10))))

    def saved_bytes(filled_only: bool) -> int:
        f = io.BytesIO()
        torch.save(buf.state_dict(filled_only=filled_only), f)
        return f.tell()

    assert saved_bytes(True) < 10 * buf.bytes_per_transition + 10_000
    assert saved_bytes(False) > buf.nbytes


def test_load_state_dict_rejects_another_capacity() -> None:
    sd = ReplayBuffer(10, OBS, ACT).state_dict()
    with pytest.raises(ValueError, match="capacity: checkpoint has 10, buffer has 20"):
        ReplayBuffer(20, OBS, ACT).load_state_dict(sd)


def test_nbytes_is_the_raw_tensor_size() -> None:
    buf = ReplayBuffer(1000, 9, 3)
    assert buf.bytes_per_transition == 4 * (2 * 9 + 3 + 1) + 1
    assert buf.nbytes == 1000 * buf.bytes_per_transition


def _bad(field: str, value: torch.Tensor) -> tuple[torch.Tensor, ...]:
    args = dict(zip(("obs", "action", "reward", "next_obs", "terminated"), step([0, 1, 2, 3]),
                    strict=True))
    args[field] = value
    return tuple(args.values())


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("action", torch.zeros(4, 2), r"action: expected shape \(n, 3\) with n = 4, got \(4, 2\)"),
        ("obs", torch.zeros(4), r"obs: expected shape \(n, 4\), got \(4,\)"),
        ("reward", torch.zeros(4, 1), r"reward: expected shape \(n,\) with n = 4, got \(4, 1\)"),
        ("next_obs", torch.zeros(3, OBS), r"next_obs: expected shape \(n, 4\) with n = 4"),
        ("terminated", torch.zeros(4), "terminated: expected dtype torch.bool, got torch.float32"),
        ("obs", torch.zeros(4, OBS, dtype=torch.long), "obs: expected a floating-point dtype"),
        ("reward", torch.zeros(4, device="meta"), "reward: expected device cpu, got meta"),
        ("action", [[0.0] * 3] * 4, "action: expected a torch.Tensor, got list"),
    ],
)
def test_add_errors_name_the_argument(field: str, value: torch.Tensor, message: str) -> None:
    buf = ReplayBuffer(10, OBS, ACT)
    with pytest.raises(ValueError, match=message):
        buf.add(*_bad(field, value))
    assert (buf.pos, buf.size) == (0, 0)


def test_add_rejects_a_batch_larger_than_the_capacity() -> None:
    buf = ReplayBuffer(3, OBS, ACT)
    with pytest.raises(ValueError, match="n = 4 transitions exceeds capacity 3"):
        buf.add(*step([0, 1, 2, 3]))


def test_sample_errors_on_empty_buffer_and_on_too_large_batch() -> None:
    buf = ReplayBuffer(10, OBS, ACT)
    with pytest.raises(ValueError, match="empty replay buffer"):
        buf.sample(1)
    buf.add(*step([0, 1, 2]))
    with pytest.raises(ValueError, match=r"batch_size: must be in \[1, 3\].*got 4"):
        buf.sample(4)


def test_add_detaches_inputs_that_require_grad() -> None:
    buf = ReplayBuffer(4, OBS, ACT)
    obs, action, reward, next_obs, terminated = step([0, 1])
    action = action.clone().requires_grad_(True)
    buf.add(obs, action * 2, reward, next_obs, terminated)
    assert not buf.action.requires_grad and buf.action.grad_fn is None
