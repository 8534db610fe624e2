"""What is reachable on bodies cut by the frame: oracles for the joints no view sees.

Reads the per-view estimates and truth that ``bench/truncation.py --save`` wrote (the cut and
whole sets, 1 and 4 views) and draws a pool of bodies from the renders' own prior (betas and
`model.data.poses.sample_pose` with `configs/synth_demo.json`'s pose settings, a seed no set
uses). A joint is *unseen* in a request when it is outside the image (``joints_vis``) in every
view of it.

Oracles (the truth's root orientation and pelvis known, so errors are pelvis-aligned and
rotation-free; the seen joints exact):

- ``mean``: each unseen joint at the pool's mean position in the root's frame;
- ``knn-k``: the mean of the unseen joints of the k pool bodies nearest to the truth's seen
  joints (root frame, squared distance summed over the seen joints): an estimate of the best
  guess of the unseen part given the seen part and the prior.

Each oracle is reported over all 17 joints with the seen joints exact, and in two composites:
the seen joints at the error today's refined fit makes on them in the cut set, and at the error
it makes on the same view instance seen whole. Against the target (cut <= 1.25 x whole,
refined, all 17 joints) this says whether any method could reach it on these renders.

Inference-side candidates (the fit's estimate with the unseen legs replaced, scored like
``bench/truncation.py``): the legs' local rotations (hip for an unseen knee, knee, ankle and
foot for an unseen ankle) set to the identity (straight legs), to the pool's chordal mean, or
to the chordal mean of the k pool bodies nearest to the *estimate's* seen joints.

    nice .venv/bin/python bench/truncation_bounds.py --saved runs/trunc/base.npz \\
        --out runs/trunc/bounds.md
"""

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402
from model.config import SynthConfig, from_dict  # noqa: E402
from model.data.poses import sample_pose  # noqa: E402
from model.evaluation.metrics import joint_errors_mm  # noqa: E402
from model.geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle  # noqa: E402
from model.training.builders import build_body  # noqa: E402

logger = logging.getLogger("bench.truncation_bounds")
# H36M-17: the knees and ankles, and the SMPL body_pose rows (joint - 1) that move them
KNEES, ANKLES = {2: 1, 5: 0}, {3: 1, 6: 0}  # H36M joint -> side (0 left, 1 right)
HIP_ROWS = (0, 1)  # left_hip, right_hip
BELOW_KNEE_ROWS = ((3, 6, 9), (4, 7, 10))  # knee, ankle, foot per side
LEG_ROWS = (0, 1, 3, 4, 6, 7, 9, 10)


def posed_joints(body: Any, betas: torch.Tensor, pose: torch.Tensor, orient: torch.Tensor,
                 chunk: int = 2048) -> torch.Tensor:
    """(N, 17, 3) H36M joints of bodies (N, 10), (N, 23, 3, 3), root (N, 3, 3), float64."""
    out = []
    with torch.inference_mode():
        for i in range(0, betas.shape[0], chunk):
            s = slice(i, i + chunk)
            out.append(body(betas[s].float(), pose[s].float(), orient[s].float(),
                            None).h36m_joints.double())
    return torch.cat(out)


def root_frame(joints: torch.Tensor, orient: torch.Tensor) -> torch.Tensor:
    """Joints (N, 17, 3) pelvis-relative in the root's frame, R^T (X - X_pelvis)."""
    return (joints - joints[:, :1]) @ orient.double()


def draw_pool(body: Any, config: SynthConfig, size: int, seed: int
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """`size` bodies of the prior: root-frame joints (P, 17, 3), body pose (P, 23, 3, 3)."""
    rngs = [np.random.default_rng([seed, i]) for i in range(size)]
    betas = torch.as_tensor(np.stack([np.clip(r.standard_normal(10), -config.betas_clip,
                                              config.betas_clip) for r in rngs]))
    eye = torch.eye(3, dtype=torch.float64)
    with torch.inference_mode():
        rest = torch.cat([body(betas[i:i + 2048].float(), eye.expand(len(betas[i:i + 2048]),
                                                                      23, 3, 3).float(),
                               eye.expand(len(betas[i:i + 2048]), 3, 3).float(),
                               None).joints.double() for i in range(0, size, 2048)])
    poses = [sample_pose(r, config.pose, rest[i].numpy()) for i, r in enumerate(rngs)]
    pose = torch.as_tensor(np.stack([p.body_pose for p in poses]))
    orient = torch.as_tensor(np.stack([p.global_orient for p in poses]))
    return root_frame(posed_joints(body, betas, pose, orient), orient), pose


def nearest(pool: torch.Tensor, target: torch.Tensor, seen: torch.Tensor, k: int
            ) -> torch.Tensor:
    """Indices (N, k) of the pool bodies (P, 17, 3) nearest to targets (N, 17, 3) over `seen`."""
    out = []
    for t, s in zip(target, seen, strict=True):
        d = ((pool - t) ** 2).sum(dim=-1) @ s.double()  # (P,)
        out.append(d.topk(k, largest=False).indices)
    return torch.stack(out)


def unseen_of(vis: np.ndarray, request: np.ndarray) -> torch.Tensor:
    """(N, 17) bool: the joint is outside the image in every view of the instance's request."""
    vis = torch.as_tensor(vis) > 0.5
    seen = torch.zeros_like(vis)
    for r in np.unique(request):
        rows = torch.as_tensor(request == r)
        seen[rows] = vis[rows].any(dim=0)
    return ~seen


def chordal_mean(rot: torch.Tensor) -> torch.Tensor:
    """The rotation nearest the mean of rotations (..., k, 3, 3) -> (..., 3, 3)."""
    u, _, vt = torch.linalg.svd(rot.mean(dim=-3))
    d = torch.det(u @ vt)
    fix = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=-1))
    return u @ fix @ vt


def replace_legs(pose: torch.Tensor, unseen: torch.Tensor, legs: torch.Tensor) -> torch.Tensor:
    """Body pose (N, 23, 3, 3) with the rotations that move unseen knees and ankles from `legs`
    ((N or 1, 23, 3, 3)): a side's hip where its knee is unseen, its knee, ankle and foot where
    its ankle is unseen."""
    out = pose.clone()
    legs = legs.expand_as(pose)
    for joint, side in KNEES.items():
        rows = unseen[:, joint]
        out[rows, HIP_ROWS[side]] = legs[rows, HIP_ROWS[side]]
    for joint, side in ANKLES.items():
        rows = unseen[:, joint]
        for r in BELOW_KNEE_ROWS[side]:
            out[rows, r] = legs[rows, r]
    return out


def mpjpe(err: torch.Tensor) -> float:
    return float(err.mean())


def analyse(saved: Any, body: Any, pool: torch.Tensor, pool_pose: torch.Tensor, k: int,
            name: str, n: int) -> dict[str, float]:
    """Every figure of one view count: the oracles and the inference-side candidates."""
    cut = {key[len(f"cut_{n}_"):]: saved[key] for key in saved.files
           if key.startswith(f"cut_{n}_")}
    whole_err = torch.as_tensor(saved[f"whole_{n}_refined_err"])
    assert (saved[f"whole_{n}_request"] == cut["request"]).all(), "the sets' plans differ"
    unseen = unseen_of(cut["vis"], cut["request"])
    gt_orient = torch.as_tensor(cut["gt_global_orient"]).double()
    truth = torch.as_tensor(cut["joints3d"]).double()
    local = root_frame(truth, gt_orient)
    refined_err = torch.as_tensor(cut["refined_err"])
    row: dict[str, float] = {"unseen": float(unseen.double().mean()),
                             "whole refined": mpjpe(whole_err),
                             "cut refined": mpjpe(refined_err),
                             "cut network": mpjpe(torch.as_tensor(cut["network_err"])),
                             "cut refined, unseen joints": float(refined_err[unseen].mean())}
    guesses = {"mean": pool.mean(dim=0).expand_as(local),
               f"knn-{k}": pool[nearest(pool, local, ~unseen, k)].mean(dim=1),
               "knn-1": pool[nearest(pool, local, ~unseen, 1)][:, 0]}
    for label, guess in guesses.items():
        err = torch.where(unseen, (guess - local).norm(dim=-1) * 1000.0, 0.0)
        row[f"oracle {label}, unseen joints"] = float(err[unseen].mean())
        row[f"oracle {label}"] = mpjpe(err)
        row[f"oracle {label} + cut refined seen"] = mpjpe(torch.where(unseen, err, refined_err))
        row[f"oracle {label} + whole refined seen"] = mpjpe(torch.where(unseen, err, whole_err))
    # inference-side: the refined estimate with its unseen legs replaced
    betas = torch.as_tensor(cut["refined_betas"]).double()
    pose = axis_angle_to_matrix(torch.as_tensor(cut["refined_pose_aa"]).double())
    orient = axis_angle_to_matrix(torch.as_tensor(cut["refined_orient_aa"]).double())
    est_local = root_frame(posed_joints(body, betas, pose, orient), orient)
    knn = nearest(pool, est_local, ~unseen, k)
    legs = {"identity": torch.eye(3, dtype=torch.float64).expand(1, 23, 3, 3),
            "pool mean": chordal_mean(pool_pose.transpose(0, 1))[None],
            f"knn-{k} of the estimate": chordal_mean(pool_pose[knn].transpose(1, 2))}
    for label, rot in legs.items():
        joints = posed_joints(body, betas, replace_legs(pose, unseen, rot), orient)
        err = joint_errors_mm(joints, truth)
        row[f"refined, legs {label}"] = mpjpe(err)
        row[f"refined, legs {label}, unseen joints"] = float(err[unseen].mean())
    logger.info("%s %d views: %s", name, n, json.dumps(row, indent=1))
    return row


def markdown(rows: dict[int, dict[str, float]], args: argparse.Namespace, seconds: float) -> str:
    lines = [f"Machine: {cpu_name()}, torch {torch.__version__}, 1 thread, {seconds:.0f} s. "
             f"Pool: {args.pool} bodies of the renders' prior (seed {args.pool_seed}).", "",
             "| figure (mm, all 17 joints unless named) | " + " | ".join(
                 f"{n} view{'s' if n > 1 else ''}" for n in rows) + " |",
             "|---|" + "---:|" * len(rows)]
    keys = list(next(iter(rows.values())))
    for key in keys:
        cells = [f"{100 * r[key]:.1f}%" if key == "unseen" else f"{r[key]:.1f}"
                 for r in rows.values()]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    lines.append("| target: 1.25 x whole refined | " + " | ".join(
        f"{1.25 * r['whole refined']:.1f}" for r in rows.values()) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--saved", type=Path, required=True, help="bench/truncation.py --save")
    parser.add_argument("--synth-config", type=Path, default=ROOT / "configs" / "synth_demo.json")
    parser.add_argument("--pool", type=int, default=20000)
    parser.add_argument("--pool-seed", type=int, default=901)
    parser.add_argument("--k", type=int, default=16)
    parser.add_argument("--views", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--legs-only", action="store_true",
                        help="only print the pool's chordal-mean leg rotations (axis-angle), "
                             "model.refine.priors.MEAN_LEGS_AA")
    args = parser.parse_args()
    torch.set_num_threads(1)
    started = time.perf_counter()
    body = build_body("")
    config = from_dict(SynthConfig, json.loads(args.synth_config.read_text()))
    pool, pool_pose = draw_pool(body, config, args.pool, args.pool_seed)
    logger.info("pool of %d drawn in %.0f s", args.pool, time.perf_counter() - started)
    if args.legs_only:
        mean = matrix_to_axis_angle(chordal_mean(pool_pose.transpose(0, 1)))
        for row in LEG_ROWS:
            logger.info("body_pose row %d: (%s)", row, ", ".join(
                f"{float(x):.3f}" for x in mean[row]))
        return
    saved = np.load(args.saved)
    rows = {n: analyse(saved, body, pool, pool_pose, args.k, "cut", n) for n in args.views}
    text = markdown(rows, args, time.perf_counter() - started)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    logger.info("wrote %s\n%s", args.out, text)


if __name__ == "__main__":
    main()
