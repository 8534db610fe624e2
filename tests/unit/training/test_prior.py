from pathlib import Path

import numpy as np
import pytest
import torch

from model.geometry.rotation import axis_angle_to_matrix
from model.training.prior import MocapPrior, PriorError


def test_cmu_mocap_layout_drops_the_root(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pose = rng.normal(size=(5, 72)) * 0.3
    np.savez(tmp_path / "cmu_mocap.npz", body_pose=pose, betas=rng.normal(size=(5, 10)))
    prior = MocapPrior.from_file(tmp_path / "cmu_mocap.npz")
    body_pose, betas = prior.sample(7, np.random.default_rng(1))
    assert body_pose.shape == (7, 23, 3, 3) and betas.shape == (7, 10)
    expected = axis_angle_to_matrix(torch.from_numpy(pose[:, 3:]).float().reshape(5, 23, 3))
    torch.testing.assert_close(prior.body_pose, expected)
    again, _ = prior.sample(7, np.random.default_rng(1))
    torch.testing.assert_close(body_pose, again)


def test_bad_mocap_files_name_the_problem(tmp_path: Path) -> None:
    np.savez(tmp_path / "a.npz", pose=np.zeros((2, 72)), betas=np.zeros((2, 10)))
    with pytest.raises(PriorError, match="body_pose"):
        MocapPrior.from_file(tmp_path / "a.npz")
    np.savez(tmp_path / "b.npz", body_pose=np.zeros((2, 50)), betas=np.zeros((2, 10)))
    with pytest.raises(PriorError, match="shape"):
        MocapPrior.from_file(tmp_path / "b.npz")
    with pytest.raises(PriorError, match="does not exist"):
        MocapPrior.from_file(tmp_path / "missing.npz")
