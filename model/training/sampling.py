"""Which samples and which of their views make up each training step: a pure function of step.

Step ``s`` takes the global positions ``s*B .. s*B + B - 1`` of an endless stream of epochs,
each epoch a fresh permutation of the dataset seeded by ``(seed, epoch)``; every sample then
draws its view count uniformly from ``min_views..max_views`` (capped by the views it has) and a
random ordered subset of its views, seeded by ``(seed, step)``. Rank ``r`` of ``W`` takes every
W-th sample of the step. Because nothing is carried between steps, resuming at step ``s``
replays exactly the batches an uninterrupted run would have seen, for any number of workers.
"""

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from torch.utils.data import Dataset, Sampler

from model.data.collate import MultiViewSample, select_views

_PERM, _VIEWS = 0, 1  # stream ids of the seed sequences


@dataclass(frozen=True)
class ViewPlan:
    """One sample of one step: a dataset index and the views to use, in order."""

    index: int
    views: tuple[int, ...]


class MultiViewDataset(Protocol):
    """What training needs of a dataset: samples and, cheaply, each sample's view count."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> MultiViewSample: ...

    def num_views(self, index: int) -> int: ...


class StepPlanner:
    """Deterministic plans for every step (see the module docstring)."""

    def __init__(
        self,
        view_counts: Sequence[int],
        batch_size: int,
        min_views: int,
        max_views: int,
        seed: int,
    ) -> None:
        if not view_counts:
            raise ValueError("the training set is empty")
        if not 1 <= min_views <= max_views:
            raise ValueError(f"need 1 <= min_views <= max_views, got {min_views}, {max_views}")
        self.view_counts = np.asarray(view_counts, dtype=np.int64)
        self.batch_size = batch_size
        self.min_views = min_views
        self.max_views = max_views
        self.seed = seed
        self._perm_cache: tuple[int, np.ndarray] | None = None

    def _permutation(self, epoch: int) -> np.ndarray:
        if self._perm_cache is None or self._perm_cache[0] != epoch:
            rng = np.random.default_rng([self.seed, _PERM, epoch])
            self._perm_cache = (epoch, rng.permutation(len(self.view_counts)))
        return self._perm_cache[1]

    def plan(self, step: int) -> list[ViewPlan]:
        """The `batch_size` samples of `step`, all ranks together."""
        n = len(self.view_counts)
        rng = np.random.default_rng([self.seed, _VIEWS, step])
        plans = []
        for pos in range(step * self.batch_size, (step + 1) * self.batch_size):
            index = int(self._permutation(pos // n)[pos % n])
            available = int(self.view_counts[index])
            high = min(self.max_views, available)
            low = min(self.min_views, high)
            count = int(rng.integers(low, high + 1))
            views = rng.choice(available, size=count, replace=False)
            plans.append(ViewPlan(index=index, views=tuple(int(v) for v in views)))
        return plans


class StepBatchSampler(Sampler[list[ViewPlan]]):
    """Yields this rank's share of the plans of steps ``start_step .. stop_step - 1``."""

    def __init__(self, planner: StepPlanner, start_step: int, stop_step: int,
                 rank: int = 0, world_size: int = 1) -> None:
        if planner.batch_size % world_size:
            raise ValueError(f"batch_size {planner.batch_size} is not divisible by the "
                             f"{world_size} ranks")
        self.planner = planner
        self.start_step = start_step
        self.stop_step = stop_step
        self.rank = rank
        self.world_size = world_size

    def __len__(self) -> int:
        return max(0, self.stop_step - self.start_step)

    def __iter__(self) -> Iterator[list[ViewPlan]]:
        for step in range(self.start_step, self.stop_step):
            yield self.planner.plan(step)[self.rank::self.world_size]


def load_views(dataset: MultiViewDataset, index: int, views: Sequence[int]) -> MultiViewSample:
    """Sample `index` with only `views`, decoding only those when the dataset can
    (``load_views``, as `SyntheticMultiView` has), else loading all and selecting."""
    loader = getattr(dataset, "load_views", None)
    if loader is not None:
        sample: MultiViewSample = loader(index, list(views))
        return sample
    return select_views(dataset[index], views)


class PlannedViews(Dataset[MultiViewSample]):
    """Wraps a dataset so that ``dataset[ViewPlan]`` loads a sample with the planned views."""

    def __init__(self, dataset: MultiViewDataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, plan: ViewPlan) -> MultiViewSample:
        return load_views(self.dataset, plan.index, plan.views)


def view_counts_of(dataset: MultiViewDataset) -> list[int]:
    """Every sample's view count, from ``num_views`` when the dataset has it, else by loading."""
    counter = getattr(dataset, "num_views", None)
    if counter is None:
        return [dataset[i].num_views for i in range(len(dataset))]
    return [int(counter(i)) for i in range(len(dataset))]
