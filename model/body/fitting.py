"""NumPy helpers for building a body model: PCA shape space, regressor fitting, weight
smoothing and a byte-deterministic ``.npz`` writer. Used by `build_default`, not at run time.
"""

import io
import zipfile
from pathlib import Path

import numpy as np

from model.body.files import SPARSE_PARTS


def shape_pca(shapes: np.ndarray, num_components: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of T-posed meshes, scaled so that betas ~ N(0, 1) reproduce the sample spread.

    Args:
        shapes: (N, M, 3) meshes, metres.
        num_components: S.

    Returns:
        mean (M, 3), shapedirs (M, 3, S) in metres per unit beta (component s times the sample
        standard deviation along it, in order of variance, sign fixed so that the largest
        entry is positive), and the explained-variance fractions (S,).
    """
    n, m, _ = shapes.shape
    flat = shapes.reshape(n, m * 3)
    mean = flat.mean(axis=0)
    centred = flat - mean
    # eigen-decomposition of the (N, N) Gram matrix: much cheaper than an SVD of (N, 3M)
    eigval, eigvec = np.linalg.eigh(centred @ centred.T)
    order = np.argsort(eigval)[::-1][:num_components]
    sing = np.sqrt(np.clip(eigval[order], 0.0, None))
    comps = (eigvec[:, order].T @ centred) / sing[:, None]  # (S, 3M) unit rows
    signs = np.sign(comps[np.arange(num_components), np.abs(comps).argmax(axis=1)])
    comps = comps * signs[:, None]
    std = sing / np.sqrt(n - 1)
    shapedirs = (comps * std[:, None]).T.reshape(m, 3, num_components)
    explained = sing**2 / np.clip(eigval, 0.0, None).sum()
    return mean.reshape(m, 3), shapedirs, explained


def nnls(a: np.ndarray, b: np.ndarray, max_iter: int = 500) -> np.ndarray:
    """Non-negative least squares ``min ||a x - b||, x >= 0`` (Lawson-Hanson active set).

    Args:
        a: (R, K) design matrix.
        b: (R,) target.

    Returns:
        (K,) the solution.
    """
    k = a.shape[1]
    x = np.zeros(k)
    passive = np.zeros(k, dtype=bool)
    ata, atb = a.T @ a, a.T @ b
    for _ in range(max_iter):
        grad = atb - ata @ x
        cand = np.where(~passive & (grad > 1e-12))[0]
        if cand.size == 0:
            break
        passive[cand[np.argmax(grad[cand])]] = True
        while True:
            idx = np.where(passive)[0]
            z = np.zeros(k)
            sub = ata[np.ix_(idx, idx)]
            try:
                z[idx] = np.linalg.solve(sub, atb[idx])
            except np.linalg.LinAlgError:  # dependent columns: fall back to least squares
                z[idx] = np.linalg.lstsq(sub, atb[idx], rcond=None)[0]
            if np.all(z[idx] > 0):
                x = z
                break
            neg = idx[z[idx] <= 0]
            alpha = np.min(x[neg] / (x[neg] - z[neg]))
            x = x + alpha * (z - x)
            passive &= x > 1e-15
            x[~passive] = 0.0
    return x


def fit_point_regressor(
    vertices: np.ndarray,
    targets: np.ndarray,
    candidates: np.ndarray,
    smoothness: float = 1e-5,
) -> np.ndarray:
    """Non-negative vertex weights, summing to 1, that reproduce a point across shapes.

    Minimises ``mean_n ||w^T V_n - p_n||^2 + smoothness * ||w - u||^2`` (u uniform over the
    candidates) subject to ``w >= 0`` and ``sum w = 1`` (imposed as a heavily weighted row).

    Args:
        vertices: (N, M, 3) meshes.
        targets: (N, 3) the point on each mesh.
        candidates: (K,) vertex indices allowed to carry weight.
        smoothness: pull towards the uniform average of the candidates, metres^2.

    Returns:
        (M,) weights, zero outside the candidates.
    """
    k = candidates.size
    n = vertices.shape[0]
    a = vertices[:, candidates].transpose(0, 2, 1).reshape(-1, k) / np.sqrt(n)  # (N*3, K)
    b = targets.reshape(-1) / np.sqrt(n)
    scale = 1e3
    rows = [a, np.sqrt(smoothness) * np.eye(k), scale * np.ones((1, k))]
    rhs = [b, np.sqrt(smoothness) * np.full(k, 1.0 / k), np.array([scale])]
    w = nnls(np.concatenate(rows), np.concatenate(rhs))
    w = w / w.sum()
    out = np.zeros(vertices.shape[1])
    out[candidates] = w
    return out


def vertex_adjacency(faces: np.ndarray, num_vertices: int) -> list[np.ndarray]:
    """Neighbour lists of a triangle mesh: (F, 3) faces -> M arrays of vertex indices."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.unique(np.sort(np.concatenate([edges, edges[:, ::-1]]), axis=1), axis=0)
    both = np.concatenate([edges, edges[:, ::-1]])
    order = np.lexsort((both[:, 1], both[:, 0]))
    both = both[order]
    splits = np.searchsorted(both[:, 0], np.arange(1, num_vertices))
    return np.split(both[:, 1], splits)


def smooth_weights(
    weights: np.ndarray, faces: np.ndarray, iterations: int, mask: np.ndarray | None = None
) -> np.ndarray:
    """Laplacian smoothing of skinning weights over the mesh; rows stay on the simplex.

    Args:
        weights: (M, J) rows summing to 1.
        faces: (F, 3).
        iterations: rounds of ``w_i <- (w_i + mean of neighbours) / 2``.
        mask: (M,) bool, the vertices allowed to change; all when None.

    Returns:
        (M, J) smoothed weights.
    """
    m = weights.shape[0]
    neighbours = vertex_adjacency(faces, m)
    counts = np.array([len(n) for n in neighbours], dtype=np.float64)
    src = np.concatenate(neighbours)
    dst = np.repeat(np.arange(m), counts.astype(np.int64))
    w = weights.copy()
    for _ in range(iterations):
        acc = np.zeros_like(w)
        np.add.at(acc, dst, w[src])
        new = 0.5 * (w + acc / counts[:, None])
        w = new if mask is None else np.where(mask[:, None], new, w)
    return np.asarray(w / w.sum(axis=1, keepdims=True))


def sparsify_rows(matrix: np.ndarray, threshold: float, max_per_row: int) -> np.ndarray:
    """Drop entries under `threshold`, keep at most `max_per_row` per row, renormalise rows."""
    out = np.where(matrix >= threshold, matrix, 0.0)
    if max_per_row < out.shape[1]:
        kth = -np.sort(-out, axis=1)[:, max_per_row - 1 : max_per_row]
        out = np.where(out >= kth, out, 0.0)
    return np.asarray(out / out.sum(axis=1, keepdims=True))


def to_csr(matrix: np.ndarray, key: str, dtype: type = np.float32) -> dict[str, np.ndarray]:
    """A dense matrix as the ``<key>__data/indices/indptr/shape`` arrays `files.read_npz` reads."""
    rows, cols = np.nonzero(matrix)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=matrix.shape[0]))])
    parts: dict[str, np.ndarray] = {
        "data": matrix[rows, cols].astype(dtype),
        "indices": cols.astype(np.int32),
        "indptr": indptr.astype(np.int32),
        "shape": np.array(matrix.shape, dtype=np.int64),
    }
    return {f"{key}__{p}": parts[p] for p in SPARSE_PARTS}


def write_npz_deterministic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write a compressed ``.npz`` whose bytes depend only on the arrays (fixed timestamps,
    sorted keys), so two builds of the same data give the same file."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        for key in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue(), compresslevel=9)
