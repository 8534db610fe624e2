"""Build helpers (NumPy only) and, marked slow, the byte-determinism of the default-body build."""

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

from model.body import fitting
from model.body.files import read_npz


def test_nnls_matches_brute_force_on_a_small_problem() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(12, 4)), rng.normal(size=12)
    x = fitting.nnls(a, b)
    assert (x >= 0).all()
    best = np.inf
    for mask in range(16):  # every support; unconstrained LS on it, kept if feasible
        idx = [i for i in range(4) if mask >> i & 1]
        z = np.zeros(4)
        if idx:
            z[idx] = np.linalg.lstsq(a[:, idx], b, rcond=None)[0]
        if (z >= 0).all():
            best = min(best, float(np.sum((a @ z - b) ** 2)))
    assert np.sum((a @ x - b) ** 2) == pytest.approx(best, rel=1e-9, abs=1e-12)


def test_point_regressor_recovers_a_convex_combination() -> None:
    rng = np.random.default_rng(1)
    verts = rng.normal(size=(30, 20, 3))
    truth = np.zeros(20)
    truth[[2, 5, 7]] = [0.2, 0.5, 0.3]
    targets = np.einsum("m,nmk->nk", truth, verts)
    w = fitting.fit_point_regressor(verts, targets, np.arange(20), smoothness=0.0)
    np.testing.assert_allclose(w, truth, atol=1e-6)


def test_shape_pca_orders_and_scales_components() -> None:
    rng = np.random.default_rng(2)
    base = rng.normal(size=(50, 3))
    dirs = rng.normal(size=(2, 50, 3))
    coeffs = rng.normal(size=(400, 2)) * [3.0, 1.0]
    shapes = base + np.einsum("ns,smk->nmk", coeffs, dirs)
    mean, shapedirs, explained = fitting.shape_pca(shapes, 2)
    np.testing.assert_allclose(mean, shapes.mean(axis=0), atol=1e-12)
    assert explained[0] > explained[1] > 0 and explained.sum() == pytest.approx(1.0)
    # projected betas have unit spread
    betas = np.linalg.lstsq(shapedirs.reshape(-1, 2), (shapes - mean).reshape(400, -1).T,
                            rcond=None)[0]  # fmt: skip
    np.testing.assert_allclose(betas.std(axis=1, ddof=1), [1.0, 1.0], rtol=1e-9)


def test_smoothing_keeps_weights_on_the_simplex() -> None:
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4]])
    weights = np.eye(5)[:, :3][[0, 1, 2, 0, 1]]
    out = fitting.smooth_weights(weights, faces, iterations=4)
    assert (out >= 0).all()
    np.testing.assert_allclose(out.sum(axis=1), 1.0)
    assert not np.allclose(out, weights)
    pruned = fitting.sparsify_rows(out, threshold=0.05, max_per_row=2)
    assert ((pruned > 0).sum(axis=1) <= 2).all()
    np.testing.assert_allclose(pruned.sum(axis=1), 1.0)


def test_npz_writer_is_byte_deterministic_and_readable(tmp_path: Path) -> None:
    matrix = np.array([[0.0, 0.5, 0.5], [1.0, 0.0, 0.0]])
    arrays = {"b": np.arange(5, dtype=np.int32), **fitting.to_csr(matrix, "m")}
    fitting.write_npz_deterministic(tmp_path / "one.npz", arrays)
    os.utime(tmp_path / "one.npz", (0, 0))
    fitting.write_npz_deterministic(tmp_path / "two.npz", dict(reversed(arrays.items())))
    assert (tmp_path / "one.npz").read_bytes() == (tmp_path / "two.npz").read_bytes()
    back = read_npz(tmp_path / "one.npz")
    np.testing.assert_array_equal(back["m"], matrix)
    np.testing.assert_array_equal(back["b"], arrays["b"])


@pytest.mark.slow
def test_build_is_byte_deterministic(tmp_path: Path) -> None:
    """Two small builds give the same bytes (needs the `assets` extra and ANNY_CACHE_DIR)."""
    pytest.importorskip("anny")
    if "ANNY_CACHE_DIR" not in os.environ:
        pytest.skip("set ANNY_CACHE_DIR (anny writes a ~1 GB cache)")
    from model.body.build_default import BuildConfig, build

    config = BuildConfig(num_shapes=60, num_holdout=10)
    digests = []
    for i in range(2):
        arrays, _ = build(config)
        fitting.write_npz_deterministic(tmp_path / f"{i}.npz", arrays)
        digests.append(hashlib.sha256((tmp_path / f"{i}.npz").read_bytes()).hexdigest())
    assert digests[0] == digests[1]
