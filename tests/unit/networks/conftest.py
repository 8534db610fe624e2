"""One intra-op thread for these tests: on a loaded 2-core machine, two OpenMP threads
spin-wait and a 0.5 s test takes 10 s. The previous setting is restored after each test."""

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
