"""eliot_lo.threads: one rule for a thread count, torch's setting set and restored in one place."""

import pytest
import torch

from eliot_lo import threads
from eliot_lo.errors import EliotError
from eliot_lo.sim import raycast


def test_one_rule_for_every_job():
    cores = threads.usable_cores()
    assert threads.resolve(None, threads.ODOMETRY_THREADS) == 1
    assert threads.resolve(None, threads.raycast_threads) == min(threads.MAX_RAYCAST_THREADS, cores)
    assert threads.resolve(0, 1) == cores and threads.resolve(3, 1) == 3
    with pytest.raises(EliotError, match=r"^--threads must be >= 0, got -1$"):
        threads.resolve(-1, 1)
    # the simulator follows the same rule: 0 is every core, not an error
    assert raycast.resolve_threads(0) == cores and raycast.resolve_threads(2) == 2
    with pytest.raises(EliotError, match=r"^threads must be >= 0, got -2$"):
        raycast.resolve_threads(-2)


def test_torch_threads_set_by_one_function_and_restored():
    before = torch.get_num_threads()
    try:
        with threads.restoring_torch_threads():
            threads.set_torch_threads(2)
            assert torch.get_num_threads() == 2
            threads.set_torch_threads(None)  # None leaves it
            assert torch.get_num_threads() == 2
        assert torch.get_num_threads() == before
    finally:
        torch.set_num_threads(before)
