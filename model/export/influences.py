"""Four skinning influences per vertex, chosen and weighted to reproduce the full skin.

A glTF skin that every viewer reads (three.js reads one set) gives a vertex 4 joints. Keeping
a vertex's 4 largest weights and renormalising them moves the vertices whose weight is spread
over more joints: on the embedded default body, the collar vertices that also follow the
neck, spine and shoulder (5 to 7 joints), by up to 19 mm with the arms raised. Here each
such vertex instead gets 3 or 4 joints, and weights on them, that reproduce its full-skin
position best over `FIT_POSES` poses of the synthetic pose prior and `RANDOM_POSES` random
turns of every joint (so that a joint the prior moves only with another still counts):

    min_w  sum_p |sum_k w_k A_{j_k}(p) v - sum_j W_j A_j(p) v|^2 + lam |w - w0|^2,
    sum_k w_k = 1,  w >= 0

(A_j(p) the skinning transforms of `model.body.lbs.rigid_transforms`, v the template vertex,
w0 the renormalised original weights, 0 on a joint the vertex has no weight on, which the
small ``lam`` term keeps where the poses cannot tell two joints apart). The joints are drawn
from the vertex's own (its `CANDIDATES` largest) and their parents and children in the tree
(up to `NEIGHBOURS`): a collar vertex that loses its 10 % neck weight follows the neck better
through the head, the neck's child, than not at all. Every subset that holds the vertex's two
largest weights is solved in closed form (KKT, the sum constraint only) for every vertex at
once; a subset whose solution has a negative weight is passed over, and of the rest the one
whose worst prior pose is best wins, the plain top-4 renormalised included. Judged by the
random turns too, the choice holds contortions better and the poses people make worse (see
bench/results/export.md: the served poses are what the file must match). A vertex with 4 or
fewer joints keeps its weights exactly. The fit runs on the template (betas = 0) once per
body (about a second of CPU for the default body) and is cached; it holds across shapes.

No 4 influences reach the full skin everywhere: over the 100 held-out poses of
bench/export.py, any 4 joints with any weights, even fitted on those very poses, leave a
collar vertex 5.0 mm off in one of them (the lower bound that bench computes; figures in
docs/service.md and bench/results/export.md).
"""

from __future__ import annotations

import itertools
import weakref
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from model.body.smpl import SMPL

MAX_INFLUENCES = 4  # joints per vertex in a glTF JOINTS_0 / WEIGHTS_0 pair
CANDIDATES = 7  # a vertex's largest weights the subsets are drawn from
NEIGHBOURS = 8  # and at most this many joints next to those in the tree
FIT_POSES = 256  # poses of the prior the fit uses and judges a vertex's joints by
RANDOM_POSES = 64  # random poses the least squares also uses, not judged by
_RANDOM_MAX_RAD = 0.4  # the random poses turn every joint by up to this, about a random axis
_RIDGE = 1e-4  # lam, relative to the mean diagonal of a vertex's normal equations
_CHUNK = 512  # vertices fitted at once (bounds the memory of the per-pose positions)
_cache: weakref.WeakKeyDictionary[SMPL, tuple[np.ndarray, np.ndarray]] = (
    weakref.WeakKeyDictionary())


def top_influences(weights: np.ndarray, count: int = MAX_INFLUENCES
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's `count` largest weights, renormalised to sum to 1.

    Args:
        weights: (M, J) skinning weights.
        count: joints kept per vertex.

    Returns:
        joints (M, count) int64, largest first, and weights (M, count) float64; a slot without
        weight points at joint 0, as glTF asks of unused influences.

    Raises:
        ValueError: a vertex has no positive weight.
    """
    import numpy as np

    order = np.argsort(-weights, axis=1, kind="stable")[:, :count]
    kept = np.take_along_axis(np.asarray(weights, dtype=np.float64), order, axis=1)
    total = kept.sum(axis=1, keepdims=True)
    if not (total > 0).all():
        raise ValueError("a vertex of the body has no positive skinning weight")
    kept = kept / total
    return np.where(kept > 0, order, 0), kept


def fitting_poses(body: SMPL, count: int = FIT_POSES, random: int = RANDOM_POSES,
                  seed: int = 0) -> np.ndarray:
    """(count + random, 23, 3, 3) poses: `count` of the synthetic prior (`model.data.poses`),
    then `random` turning every joint by up to `_RANDOM_MAX_RAD` about a random axis."""
    import numpy as np
    import torch

    from model.config import PoseConfig
    from model.data.poses import sample_pose
    from model.geometry.rotation import axis_angle_to_matrix

    rng = np.random.default_rng(seed)
    device = body.v_template.device  # the body may sit on a GPU
    with torch.no_grad():  # the rest joints at betas = 0, for the prior's collision check
        rest = body.joints(betas=torch.zeros(1, body.num_betas, device=device),
                           body_pose=torch.eye(3, device=device).expand(1, 23, 3, 3),
                           global_orient=torch.eye(3, device=device)[None]
                           ).joints[0].double().cpu().numpy()
    config = PoseConfig()
    prior = np.stack([sample_pose(rng, config, rest).body_pose for _ in range(count)])
    axes = rng.normal(size=(random, 23, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = rng.uniform(0.0, _RANDOM_MAX_RAD, size=(random, 23, 1))
    turns = axis_angle_to_matrix(torch.from_numpy(axes * angles)).numpy()
    return np.concatenate([prior, turns.reshape(random, 23, 3, 3)])


def fitted_influences(body: SMPL, body_poses: np.ndarray | None = None,
                      count: int = MAX_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's `count` joints and weights, fitted to reproduce the full skin.

    Args:
        body: the SMPL layer.
        body_poses: (P, 23, 3, 3) poses to fit over and judge by; None: `fitting_poses`,
            judged by the prior's alone (and the result is cached for `body`).
        count: joints kept per vertex.

    Returns:
        joints (M, count) int64 and weights (M, count) float64 (rows sum to 1, >= 0).
    """
    if body_poses is None and body in _cache:
        return _cache[body]
    if body_poses is None:
        result = _fit(body, fitting_poses(body), count, judged=FIT_POSES)
    else:
        result = _fit(body, body_poses, count, judged=len(body_poses))
    if body_poses is None:
        _cache[body] = result
    return result


def _fit(body: SMPL, body_poses: np.ndarray, count: int, judged: int
         ) -> tuple[np.ndarray, np.ndarray]:
    """`fitted_influences` over `body_poses`, the first `judged` of them choosing the joints."""
    import numpy as np
    import torch

    from model.body.lbs import rigid_transforms, vertices_to_joints

    weights = body.lbs_weights.detach().cpu().double().numpy()  # (M, 24)
    joints, kept = top_influences(weights, count)
    spread = np.nonzero((weights > 0).sum(axis=1) > count)[0]  # vertices that lose weight
    if spread.size == 0:
        return joints, kept
    template = body.v_template.detach().cpu().double()  # the body may sit on a GPU
    rest_joints = vertices_to_joints(body.J_regressor.detach().cpu().double(), template[None])
    poses = torch.from_numpy(np.asarray(body_poses, dtype=np.float64))
    rotmats = torch.cat([torch.eye(3, dtype=poses.dtype).expand(len(poses), 1, 3, 3), poses], 1)
    with torch.no_grad():
        _, transforms = rigid_transforms(rotmats, rest_joints.expand(len(poses), -1, -1),
                                         body.parents.cpu())
    a = transforms.numpy()[:, :, :3]  # (P, 24, 3, 4)
    for start in range(0, spread.size, _CHUNK):
        rows = spread[start:start + _CHUNK]
        j, w = _fit_vertices(template.numpy()[rows], weights[rows], a, count,
                             body.parents.cpu().numpy(), judged)
        joints[rows], kept[rows] = j, w
    return joints, kept


def candidate_joints(weights: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(N, CANDIDATES + NEIGHBOURS) int64: each vertex's joints, largest weight first, then
    the parents and children of those joints that it has no weight on; -1 pads."""
    import numpy as np

    n = len(weights)
    out = np.full((n, CANDIDATES + NEIGHBOURS), -1, dtype=np.int64)
    order = np.argsort(-weights, axis=1, kind="stable")[:, :CANDIDATES]
    for i in range(n):
        own = [int(j) for j in order[i] if weights[i, j] > 0]
        near: list[int] = []
        for j in own:
            for k in [int(parents[j]), *np.nonzero(parents == j)[0].tolist()]:
                if k >= 0 and k not in own and k not in near:
                    near.append(k)
        row = own + near[:NEIGHBOURS]
        out[i, :len(row)] = row
    return out


def _fit_vertices(vertices: np.ndarray, weights: np.ndarray, a: np.ndarray, count: int,
                  parents: np.ndarray, judged: int) -> tuple[np.ndarray, np.ndarray]:
    """The fit of `fitted_influences` for N vertices: (N, 3) rest positions, (N, 24) weights,
    skinning transforms a (P, 24, 3, 4) whose first `judged` poses choose the joints, the
    (24,) joint tree."""
    import numpy as np

    n = len(vertices)
    cand = candidate_joints(weights, parents)  # (N, C), -1 pads
    present = cand >= 0
    safe = np.where(present, cand, 0)
    homog = np.concatenate([vertices, np.ones((n, 1))], axis=1)  # (N, 4)
    # Y[n, c, p] = A_{cand[n, c]}(p) v_n;  T[n, p] = sum_j W_nj A_j(p) v_n
    y = np.stack([np.einsum("pnrk,nk->npr", a[:, safe[:, c]], homog)
                  for c in range(cand.shape[1])], axis=1).reshape(n, cand.shape[1], -1)  # (N,C,3P)
    t = np.einsum("nprk,nk->npr", np.einsum("nj,pjrk->nprk", weights, a), homog)
    t = t.reshape(n, -1)  # (N, 3P)
    w_cand = np.where(present, np.take_along_axis(weights, safe, axis=1), 0.0)  # (N, C)

    def worst_pose(w: np.ndarray, ys: np.ndarray) -> np.ndarray:
        residual = np.einsum("nk,nkq->nq", w, ys[..., :3 * judged]) - t[:, :3 * judged]
        out: np.ndarray = np.linalg.norm(residual.reshape(n, -1, 3), axis=-1).max(axis=1)
        return out  # (N,) over the judged poses

    # the plain top-`count` renormalised: what a fitted subset has to beat
    best_joints = safe[:, :count].copy()
    best_weights = w_cand[:, :count] / w_cand[:, :count].sum(axis=1, keepdims=True)
    best_err = worst_pose(best_weights, y[:, :count])
    for cols in _subsets(cand.shape[1], count):
        k = len(cols)
        valid = present[:, cols].all(axis=1)
        ys = y[:, cols]  # (N, k, 3P)
        w0 = w_cand[:, cols]  # (N, k): the original weights (0 on a neighbour joint)
        w0 = w0 / np.maximum(w0.sum(axis=1, keepdims=True), 1e-300)
        gram = ys @ ys.transpose(0, 2, 1)  # (N, k, k)
        lam = _RIDGE * np.trace(gram, axis1=1, axis2=2)[:, None] / k  # (N, 1)
        rhs = np.einsum("nkq,nq->nk", ys, t) + lam * w0
        kkt = np.zeros((n, k + 1, k + 1))
        kkt[:, :k, :k] = gram + lam[:, :, None] * np.eye(k)
        kkt[:, :k, k] = kkt[:, k, :k] = 1.0  # sum_k w_k = 1 (its multiplier)
        sol = np.linalg.solve(kkt, np.concatenate([rhs, np.ones((n, 1))], 1)[..., None])
        w = sol[:, :k, 0]  # (N, k)
        err = worst_pose(w, ys)  # (N,)
        better = valid & (w >= 0).all(axis=1) & (err < best_err)
        best_err[better] = err[better]
        best_joints[better] = 0
        best_joints[better, :k] = safe[better][:, cols]
        best_weights[better] = 0.0
        best_weights[better, :k] = w[better]
    best_weights /= best_weights.sum(axis=1, keepdims=True)
    best_joints[best_weights == 0] = 0  # unused slots point at joint 0
    return best_joints, best_weights


def _subsets(columns: int, count: int) -> list[list[int]]:
    """The candidate columns a fit tries: `count` or `count - 1` of them, the vertex's two
    largest weights (columns 0 and 1) always among them."""
    rest = range(2, columns)
    return [[0, 1, *more] for k in (count - 3, count - 2) if k >= 0
            for more in itertools.combinations(rest, k)]
