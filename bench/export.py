"""What the export formats cost, and how far the rigged GLB's skin lies from the served body.

On the embedded default body (13,348 vertices, 26,692 triangles) and reconstructions built
from poses of the synthetic prior with random betas (tests/unit/export/support.py: the layout
the Predictor returns), in one process:

- cost: `reconstruction_glb` (today's GLB, trimesh), `rigged_glb` (skinned, hand-written;
  the influences fitted once per body and cached, that one-time fit timed apart),
  `smpl_npz` and `body_obj`: the median wall and CPU time of ``--repeats`` calls each, calls
  interleaved so that the machine's load falls on all alike, and the file sizes;
- skinning error: over ``--poses`` poses no fit saw (the prior's, and random turns of every
  joint up to ``--turns-rad``), the distance between the rigged file's skinned vertices
  (glTF's equation, `skin_rig`) and the served ones, with the fitted influences and with each
  vertex's 4 largest weights renormalised: the worst vertex over all poses, the worst vertex
  of the median pose, the 99.99th percentile and the mean.

    nice .venv/bin/python bench/export.py --out bench/results/export.md
"""

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402


def _machine() -> str:
    return (f"{cpu_name()}, {os.cpu_count()} logical CPUs, "
            f"{platform.system()} {platform.release()}")


def _time(calls: dict[str, Callable[[], bytes]], repeats: int
          ) -> dict[str, tuple[float, float, int]]:
    """name -> (median wall ms, median CPU ms, bytes), the calls interleaved."""
    wall: dict[str, list[float]] = {name: [] for name in calls}
    cpu: dict[str, list[float]] = {name: [] for name in calls}
    size = {name: len(call()) for name, call in calls.items()}  # warm-up
    for _ in range(repeats):
        for name, call in calls.items():
            w, c = time.perf_counter(), time.process_time()
            call()
            wall[name].append((time.perf_counter() - w) * 1e3)
            cpu[name].append((time.process_time() - c) * 1e3)
    return {name: (float(np.median(wall[name])), float(np.median(cpu[name])), size[name])
            for name in calls}


def _random_turns(rng: np.random.Generator, count: int, max_rad: float) -> list[np.ndarray]:
    """`count` poses turning every joint by up to `max_rad` about a random axis."""
    import torch

    from model.geometry.rotation import axis_angle_to_matrix

    axes = rng.normal(size=(count, 23, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    aa = axes * rng.uniform(0.0, max_rad, size=(count, 23, 1))
    return list(axis_angle_to_matrix(torch.from_numpy(aa)).numpy())


def _floor(body: object, recs: list, vertex: int, rounds: int = 150  # type: ignore[type-arg]
           ) -> tuple[float, tuple[int, ...]]:
    """A lower bound, mm, on the worst pose of `vertex` under ANY 4 of the 24 joints with any
    weights summing to 1, fitted on `recs` themselves, and the 4 joints that reach it.

    For pose weights u >= 0 summing to 1, min_w sum_p u_p |r_p(w)|^2 <= min_w max_p |r_p(w)|^2
    (w >= 0 dropped, which only lowers the left side): each round's weighted least squares
    bounds the minimax of a 4-subset from below; Lawson's update u_p <- u_p |r_p| tightens it.
    The smallest bound over all C(24, 4) subsets (which hold every smaller one) bounds every
    choice of 4 influences from below."""
    import itertools

    import torch

    from model.body.joints import SMPL_PARENTS
    from model.body.lbs import rigid_transforms
    from model.export.rigged import body_rig

    ys, ts = [], []
    for rec in recs:
        rig = body_rig(body, rec.betas)  # type: ignore[arg-type]
        rot = np.concatenate([np.eye(3)[None], np.asarray(rec.body_pose, dtype=np.float64)])
        with torch.no_grad():
            _, a = rigid_transforms(torch.from_numpy(rot)[None],
                                    torch.from_numpy(rig.rest_joints)[None],
                                    torch.tensor(SMPL_PARENTS, dtype=torch.int64))
        ys.append(a[0, :, :3].numpy() @ np.append(rig.rest_vertices[vertex], 1.0))  # (24, 3)
        ts.append(np.asarray(rec.vertices[vertex], dtype=np.float64))
    y, t = np.stack(ys, axis=1), np.stack(ts)  # (24, P, 3), (P, 3)
    subsets = np.array(list(itertools.combinations(range(24), 4)))  # (S, 4)
    ysub = y[subsets]  # (S, 4, P, 3)
    u = np.full((len(subsets), len(t)), 1.0 / len(t))
    bound = np.zeros(len(subsets))
    kkt = np.zeros((len(subsets), 5, 5))
    kkt[:, :4, 4] = kkt[:, 4, :4] = 1.0
    flat, target = ysub.reshape(len(subsets), 4, -1), t.reshape(-1)  # (S, 4, 3P), (3P,)
    for _ in range(rounds):
        weighted = flat * np.repeat(u, 3, axis=1)[:, None]  # u_p on x, y and z of pose p
        kkt[:, :4, :4] = weighted @ flat.transpose(0, 2, 1)
        rhs = np.concatenate([weighted @ target, np.ones((len(subsets), 1))], axis=1)
        w = np.linalg.solve(kkt, rhs[..., None])[:, :4, 0]
        err = np.linalg.norm((np.einsum("sk,skq->sq", w, flat) - target)
                             .reshape(len(subsets), -1, 3), axis=-1)  # (S, P)
        bound = np.maximum(bound, np.sqrt((u * err**2).sum(axis=1)))
        u = u * err
        u /= u.sum(axis=1, keepdims=True)
    best = int(np.argmin(bound))
    return float(bound[best]) * 1e3, tuple(int(j) for j in subsets[best])


def _errors(poses: int, seed: int, turns_rad: float, floors: int
            ) -> tuple[dict[str, dict[str, float]], list[tuple[int, float, float, str]]]:
    """Skinning error statistics, mm: (pose set, influences) -> figures; and for the `floors`
    vertices of the fitted rig worst over the prior poses: (vertex, its worst, the `_floor`
    bound, the bound's joints)."""
    import dataclasses

    import torch

    from model.body.smpl import load_default_body
    from model.export.rigged import body_rig, skin_rig
    from tests.support.export import make_reconstruction

    body = load_default_body()
    rng = np.random.default_rng(seed)
    prior = [make_reconstruction(body, rng, num_views=1) for _ in range(poses)]
    turned = []
    for rec, pose in zip(prior, _random_turns(rng, poses, turns_rad), strict=True):
        with torch.no_grad():
            out = body(betas=torch.tensor(rec.betas, dtype=torch.float32)[None],
                       body_pose=torch.from_numpy(pose).float()[None],
                       global_orient=torch.eye(3)[None])
        turned.append(dataclasses.replace(rec, body_pose=pose, vertices=out.vertices[0].numpy()))
    out_stats = {}
    for pose_set, recs in (("prior", prior), (f"random turns <= {turns_rad:g} rad", turned)):
        for name, fitted in (("fitted", True), ("4 largest, renormalised", False)):
            worst, gaps = [], []
            per_vertex = np.zeros(body.num_vertices)
            for rec in recs:
                drawn = skin_rig(body_rig(body, rec.betas, fitted=fitted), rec.body_pose)
                gap = np.linalg.norm(drawn - rec.vertices, axis=1) * 1e3
                worst.append(float(gap.max()))
                gaps.append(gap)
                per_vertex = np.maximum(per_vertex, gap)
            if pose_set == "prior" and fitted:
                worst_vertices = [(int(v), float(per_vertex[v]))
                                  for v in np.argsort(-per_vertex)[:floors]]
            every = np.concatenate(gaps)
            out_stats[f"{pose_set} | {name}"] = {
                "max": max(worst), "median_pose_max": float(np.median(worst)),
                "p9999": float(np.percentile(every, 99.99)), "mean": float(every.mean()),
                "over_5mm_poses": float(np.mean(np.array(worst) > 5.0))}
    from model.body.joints import SMPL_JOINT_NAMES

    bounds = []
    for vertex, err in worst_vertices:
        bound, joints = _floor(body, prior, vertex)
        bounds.append((vertex, err, bound, ", ".join(SMPL_JOINT_NAMES[j] for j in joints)))
    return out_stats, bounds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--views", type=int, default=4)
    parser.add_argument("--poses", type=int, default=100)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--turns-rad", type=float, default=0.8,
                        help="largest turn of every joint in the random poses")
    parser.add_argument("--floors", type=int, default=8,
                        help="worst vertices the 4-influence lower bound is computed for")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    from model.body.smpl import load_default_body
    from model.export.glb import reconstruction_glb
    from model.export.influences import FIT_POSES, fitted_influences
    from model.export.npz import smpl_npz
    from model.export.obj import body_obj
    from model.export.rigged import rigged_glb
    from tests.support.export import make_reconstruction

    load_start = os.getloadavg()
    body = load_default_body()
    rec = make_reconstruction(body, np.random.default_rng(0), num_views=args.views)
    w, c = time.perf_counter(), time.process_time()
    fitted_influences(body)
    fit_wall, fit_cpu = (time.perf_counter() - w) * 1e3, (time.process_time() - c) * 1e3
    timing = _time({
        "reconstruction_glb (today's GLB)": lambda: reconstruction_glb(rec),
        "rigged_glb": lambda: rigged_glb(rec, body),
        "smpl_npz": lambda: smpl_npz(rec),
        "body_obj": lambda: body_obj(rec),
    }, args.repeats)
    errors, bounds = _errors(args.poses, args.seed, args.turns_rad, args.floors)
    load_end = os.getloadavg()

    plain = timing["reconstruction_glb (today's GLB)"]
    lines = [
        "# Export formats: cost and the rigged GLB's skinning error",
        "",
        f"Machine: {_machine()}. Load average {load_start[0]:.1f} at the start and "
        f"{load_end[0]:.1f} at the end (1 min; the machine is shared). One torch thread.",
        f"Command: `nice .venv/bin/python bench/export.py --repeats {args.repeats} --views "
        f"{args.views} --poses {args.poses} --seed {args.seed} --turns-rad {args.turns_rad:g} "
        f"--floors {args.floors}`.",
        "",
        f"Default body (13,348 vertices, 26,692 triangles), {args.views} views; median of "
        f"{args.repeats} calls each, interleaved.",
        "",
        "| export | wall ms | CPU ms | x today's GLB (CPU) | bytes |",
        "|---|---|---|---|---|",
    ]
    for name, (wall, cpu, size) in timing.items():
        lines.append(f"| {name} | {wall:.1f} | {cpu:.1f} | {cpu / plain[1]:.2f} | {size:,} |")
    lines += [
        "",
        f"The influences `rigged_glb` uses are fitted once per body and cached: {fit_wall:.0f} ms "
        f"wall, {fit_cpu:.0f} ms CPU on the first call (not in the table).",
        "",
        f"Skinning error of the rigged file against the served vertices, mm, over {args.poses} "
        f"poses of the synthetic prior with random betas (seed {args.seed}; the fit used "
        f"{FIT_POSES} other poses of the prior, seed 0, betas 0), and the same bodies with every "
        f"joint turned by up to {args.turns_rad:g} rad about a random axis (contortions no "
        "person makes, which the fit never saw). The default body has no pose correctives, so "
        "this is the 4 influences' alone.",
        "",
        "| poses | influences | worst vertex, all poses | worst vertex, median pose | "
        "99.99th pct | mean | poses with a vertex > 5 mm |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, e in errors.items():
        lines.append(f"| {name} | {e['max']:.2f} | {e['median_pose_max']:.2f} | "
                     f"{e['p9999']:.2f} | {e['mean']:.4f} | {e['over_5mm_poses']:.0%} |")
    lines += [
        "",
        "What no 4 influences can beat: for the vertices worst over the prior poses, a lower "
        "bound on the worst pose under any 4 of the 24 joints with any weights, fitted on "
        "these very poses (`_floor`: pose-weighted least squares over all C(24, 4) subsets, "
        "Lawson's weights, 150 rounds).",
        "",
        "| vertex | fitted rig's worst, mm | no 4 influences below, mm | the bound's joints |",
        "|---|---|---|---|",
    ]
    for vertex, err, bound, joints in bounds:
        lines.append(f"| {vertex} | {err:.2f} | {bound:.2f} | {joints} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
