"""BlazePose (model.keypoints) against the truth and against HOG on synthetic full images.

Test sets (made with ``--full-images``; 1000x1000 images, training rig unless named):

    uhmr synth --out data/kp/test_train_look --config configs/synth_demo.json \
        --num-samples 60 --seed 11 --views 4 4 --full-images
    uhmr synth --out data/kp/test_default_look --num-samples 60 --seed 12 --views 4 4 --full-images
    uhmr synth --out data/kp/test_high --num-samples 40 --seed 13 --rig high --views 4 4 \
        --full-images
    nice .venv/bin/python bench/keypoints.py data/kp/test_train_look data/kp/test_default_look \
        data/kp/test_high --out bench/results/keypoints.md

Per view: BlazePose on the full image with no box (detector, tile search, landmarks), the
landmark model alone in the true person box, and OpenCV's HOG (`HogPersonDetector`). 2D
errors are in px at a 256 px crop (the view's stored crop side scaled to 256) for
(a) BlazePose's point against the projected true H36M joint of the same name, and (b) against
the joint map's point (`model.keypoints.joint_map`) on the true body, which is what a fit to
these keypoints uses. PCK counts a point within 5% / 10% of the true box's longer side;
detection misses count as failures in "PCK, all views". A view is "swapped" when exchanging
BlazePose's left and right limb points lowers their median error by half; a left/right pair
(hips, knees, ankles, shoulders, elbows, wrists) is "swapped" when exchanging its two points
lowers their summed error by half and by more than 10% of the box. Times are medians
over views, after a warm-up, in one process with 1 and with 2 LiteRT threads; on a busy
machine ``--timing-only`` reruns just that section of the results file.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402
from model.body.joints import H36M_JOINT_NAMES  # noqa: E402
from model.body.smpl import load_default_body  # noqa: E402
from model.inference.detection import HogPersonDetector  # noqa: E402
from model.keypoints.blazepose import BlazePose, KeypointConfig  # noqa: E402
from model.keypoints.build_joint_map import camera_vertices, iter_views, project  # noqa: E402
from model.keypoints.detector import box_iou  # noqa: E402
from model.keypoints.joint_map import BLAZEPOSE_FLIP, BLAZEPOSE_NAMES, load_joint_map  # noqa: E402

COMMANDS = [
    "uhmr synth --out data/kp/test_train_look --config configs/synth_demo.json "
    "--num-samples 60 --seed 11 --views 4 4 --full-images",
    "uhmr synth --out data/kp/test_default_look --num-samples 60 --seed 12 --views 4 4 "
    "--full-images",
    "uhmr synth --out data/kp/test_high --num-samples 40 --seed 13 --rig high --views 4 4 "
    "--full-images",
    "nice .venv/bin/python bench/keypoints.py data/kp/test_train_look data/kp/test_default_look "
    "data/kp/test_high --out bench/results/keypoints.md",
]
GROUPS = {  # joint group -> BlazePose names
    "hips": ("left_hip", "right_hip"), "knees": ("left_knee", "right_knee"),
    "ankles": ("left_ankle", "right_ankle"), "shoulders": ("left_shoulder", "right_shoulder"),
    "elbows": ("left_elbow", "right_elbow"), "wrists": ("left_wrist", "right_wrist"),
    "head (nose)": ("nose",), "feet (heel, toes)": ("left_heel", "right_heel",
                                                    "left_foot_index", "right_foot_index"),
}  # fmt: skip
LIMBS = [BLAZEPOSE_NAMES.index(n) for g in ("hips", "knees", "ankles", "shoulders", "elbows",
                                            "wrists") for n in GROUPS[g]]


def _h36m_index(name: str) -> int | None:
    return H36M_JOINT_NAMES.index(name) if name in H36M_JOINT_NAMES else None


def _errors(kp: np.ndarray | None, h36m: np.ndarray, mapped: np.ndarray, jm_pos: dict[int, int]
            ) -> tuple[np.ndarray, np.ndarray]:
    """(33,) errors, full-image px, against the H36M joint of the name and the joint map's
    point; nan where the point has neither or nobody was found."""
    e_h36m, e_map = np.full(33, np.nan), np.full(33, np.nan)
    if kp is None:
        return e_h36m, e_map
    for p, name in enumerate(BLAZEPOSE_NAMES):
        h = _h36m_index(name)
        if h is not None:
            e_h36m[p] = np.linalg.norm(kp[p] - h36m[h])
        if p in jm_pos:
            e_map[p] = np.linalg.norm(kp[p] - mapped[jm_pos[p]])
    return e_h36m, e_map


def evaluate(root: str, model: BlazePose, hog: HogPersonDetector, body: torch.nn.Module
             ) -> dict[str, object]:
    """All per-view measurements of one set."""
    jm = load_joint_map(num_vertices=int(body.num_vertices))
    jm_rows = jm.regressor.double().numpy()
    jm_pos = {p: i for i, p in enumerate(jm.indices)}
    rec: dict[str, list] = {k: [] for k in ("found", "hog_found", "bp_iou", "hog_iou",
                                            "err_h36m", "err_map", "err_box", "size", "scale",
                                            "swapped", "pairs_swapped")}
    for view in iter_views(root):
        a = view.arrays
        gt_box = a["person_box"].astype(np.float64)
        size = float(max(gt_box[2] - gt_box[0], gt_box[3] - gt_box[1]))
        scale = 256.0 / float(a["crop_side"])
        verts = camera_vertices(body, view)
        mapped = project(a["k"].astype(np.float64), jm_rows @ verts)  # (K, 2)
        h36m = a["joints2d_full"].astype(np.float64)
        res = model(view.image)
        hog_box = hog(view.image)
        res_box = model(view.image, tuple(float(v) for v in gt_box))
        rec["found"].append(res is not None)
        rec["hog_found"].append(hog_box is not None)
        rec["bp_iou"].append(0.0 if res is None else
                             float(box_iou(np.asarray(res.box), gt_box[None])[0]))
        rec["hog_iou"].append(0.0 if hog_box is None else
                              float(box_iou(np.asarray(hog_box), gt_box[None])[0]))
        rec["size"].append(size)
        rec["scale"].append(scale)

        e_h36m, e_map = _errors(None if res is None else res.keypoints, h36m, mapped, jm_pos)
        rec["err_h36m"].append(e_h36m)
        rec["err_map"].append(e_map)
        rec["err_box"].append(_errors(None if res_box is None else res_box.keypoints, h36m,
                                      mapped, jm_pos)[1])
        swapped, pairs = False, 0
        if res is not None:
            kp = res.keypoints.astype(np.float64)
            flipped = kp[list(BLAZEPOSE_FLIP)]
            straight = np.median([np.linalg.norm(kp[p] - mapped[jm_pos[p]]) for p in LIMBS])
            crossed = np.median([np.linalg.norm(flipped[p] - mapped[jm_pos[p]]) for p in LIMBS])
            swapped = bool(crossed < 0.5 * straight)
            for group in ("hips", "knees", "ankles", "shoulders", "elbows", "wrists"):
                i, j = (BLAZEPOSE_NAMES.index(n) for n in GROUPS[group])
                same = (np.linalg.norm(kp[i] - mapped[jm_pos[i]])
                        + np.linalg.norm(kp[j] - mapped[jm_pos[j]]))
                cross = (np.linalg.norm(kp[j] - mapped[jm_pos[i]])
                         + np.linalg.norm(kp[i] - mapped[jm_pos[j]]))
                pairs += int(cross < 0.5 * same and same - cross > 0.1 * size)
        rec["swapped"].append(swapped)
        rec["pairs_swapped"].append(pairs)
    return {k: np.asarray(v) for k, v in rec.items()}


def _group_rows(r: dict, key: str) -> list[str]:
    """Median px at 256 and PCK (detected views / all views) per joint group."""
    err = r[key]  # (N, 33) px in the full image, nan where not measured
    found = ~np.isnan(err).all(axis=1)
    rows = []
    for group, names in GROUPS.items():
        idx = [BLAZEPOSE_NAMES.index(n) for n in names]
        e = err[:, idx]
        if np.isnan(e[found]).all():
            continue
        px256 = (e * r["scale"][:, None])[found]
        rel = e / r["size"][:, None]
        pck = [float(np.nanmean(rel[found] <= t)) for t in (0.05, 0.10)]
        pck_all = [float(np.mean(np.where(np.isnan(rel), False, rel <= t))) for t in (0.05, 0.10)]
        rows.append(f"| {group} | {np.nanmedian(px256):.1f} | {100 * pck[0]:.0f}% | "
                    f"{100 * pck[1]:.0f}% | {100 * pck_all[0]:.0f}% | {100 * pck_all[1]:.0f}% |")
    return rows


def timing(views: list[np.ndarray], boxes: list[tuple[float, ...]], threads: int
           ) -> list[tuple[float, float]]:
    """Median (wall, process CPU) ms per view of: the detector (whole image, one pass), the
    detector as run (tile search when needed), one landmark pass (crop, model, decoding) on
    the detector's region, the call with a given box (two landmark passes), the whole call
    without a box, and HOG (OpenCV at `threads` threads)."""
    import cv2

    cv2.setNumThreads(threads)
    model = BlazePose(KeypointConfig(num_threads=threads))
    hog = HogPersonDetector()
    model(views[0])
    hog(views[0])
    rois = [model.detect(v) for v in views]

    def med(fn) -> tuple[float, float]:  # noqa: ANN001
        wall, cpu = [], []
        for i in range(len(views)):
            t0, c0 = time.perf_counter(), time.process_time()
            fn(i)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))

    def one_pass(i: int) -> None:
        found = rois[i]
        if found is not None:
            model.landmarks(views[i], found[0])

    return [med(lambda i: model._detect_once(views[i])),
            med(lambda i: model.detect(views[i])),
            med(one_pass),
            med(lambda i: model(views[i], boxes[i])),
            med(lambda i: model(views[i])),
            med(lambda i: hog(views[i]))]


def timing_section(root: str, num_views: int) -> list[str]:
    """The "Time per view" section of the results."""
    views, boxes = [], []
    for view in iter_views(root):
        views.append(view.image)
        boxes.append(tuple(float(v) for v in view.arrays["person_box"]))
        if len(views) >= num_views:
            break
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    lines = ["## Time per view", "",
             f"{len(views)} views of {Path(root).name} (1000x1000), median ms per view, wall "
             f"clock / CPU time of the process (all its threads). Load average before timing: "
             f"{load} on {os.cpu_count()} CPUs: where it is above the CPU count, wall clock "
             "includes waiting for the CPU and the CPU column is the better figure. Timed by "
             f"`nice .venv/bin/python {' '.join(sys.argv)}`.", "",
             "| LiteRT threads | detector, one pass | detector as run (tiles when needed) | "
             "one landmark pass | call with a box (2 passes) | call without a box | HOG |",
             "|---:|---|---|---|---|---|---|"]
    for threads in (1, 2):
        t = timing(views, boxes, threads)
        lines.append(f"| {threads} | " + " | ".join(f"{w:.1f} / {c:.1f}" for w, c in t) + " |")
    lines += ["", "Throughput of the whole no-box call, 1 LiteRT thread per interpreter: "
              + ", ".join(f"{w} worker thread{'s' if w > 1 else ''} {throughput(views, w):.1f} "
                          "views/s" for w in (1, 2)) + ".",
              "", "Batching the landmark model (`resize_tensor_input` to N regions, 1 thread; "
              "outputs equal to the one-region ones): wall ms per region "
              + ", ".join(f"batch {n} {ms:.1f}" for n, ms in batch_timing()) + "."]
    return lines


def throughput(views: list[np.ndarray], workers: int) -> float:
    """Views per second of `BlazePose()(view)` over all views with `workers` threads."""
    from concurrent.futures import ThreadPoolExecutor

    model = BlazePose()
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(model, views[:workers]))  # warm each thread's interpreters
        t0 = time.perf_counter()
        list(pool.map(model, views))
    return len(views) / (time.perf_counter() - t0)


def batch_timing(repeats: int = 5) -> list[tuple[int, float]]:
    """Median ms per region of the landmark model run on batches of 1 and 4 regions."""
    from ai_edge_litert.interpreter import Interpreter

    from model.keypoints.runtime import LANDMARK_PATH

    out = []
    x = np.random.default_rng(0).random((1, 256, 256, 3), dtype=np.float32)
    for n in (1, 4):
        it = Interpreter(model_path=str(LANDMARK_PATH), num_threads=1)
        idx = it.get_input_details()[0]["index"]
        it.resize_tensor_input(idx, [n, 256, 256, 3])
        it.allocate_tensors()
        batch = np.repeat(x, n, axis=0)
        times = []
        for _ in range(repeats + 1):
            t0 = time.perf_counter()
            it.set_tensor(idx, batch)
            it.invoke()
            times.append((time.perf_counter() - t0) / n)
        out.append((n, 1e3 * float(np.median(times[1:]))))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="+", help="synthetic sets made with --full-images")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/keypoints.md")
    parser.add_argument("--timing-views", type=int, default=40)
    parser.add_argument("--refine-passes", type=int, default=KeypointConfig().refine_passes,
                        help="extra landmark passes (KeypointConfig.refine_passes), to weigh a "
                             "pass's accuracy against its cost")
    parser.add_argument("--timing-only", action="store_true",
                        help="rerun the timing of the last set only and replace that section "
                             "of --out (for a quieter machine)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.timing_only:
        old = args.out.read_text().split("\n## Time per view")[0]
        args.out.write_text(old + "\n" + "\n".join(timing_section(args.roots[-1],
                                                                   args.timing_views)) + "\n")
        print(args.out.read_text())
        return
    body = load_default_body()
    model = BlazePose(KeypointConfig(refine_passes=args.refine_passes))
    hog = HogPersonDetector()
    lines = ["# BlazePose keypoints on synthetic renders, and against HOG", "",
             f"Extra landmark passes (refine_passes): {args.refine_passes}.", "",
             f"Machine: {cpu_name()}, {os.cpu_count()} logical CPUs, {platform.system()} "
             f"{platform.release()}. Load average at the start: "
             + " / ".join(f"{x:.1f}" for x in os.getloadavg()) + " (the machine is shared).",
             "", "Commands:", "", "```"]
    lines += [*COMMANDS, "```", "", " ".join(next(p for p in (__doc__ or "").split("\n\n")
                                           if p.startswith("Per view")).split()), ""]
    detect_rows: list[str] = []
    sections: list[str] = []
    for root in args.roots:
        t0 = time.perf_counter()
        r = evaluate(root, model, hog, body)
        name = Path(root).name
        n = len(r["found"])
        detect_rows.append(
            f"| {name} | {n} | {100 * r['found'].mean():.1f}% | "
            f"{100 * (r['bp_iou'] >= 0.5).mean():.1f}% | {np.median(r['bp_iou']):.2f} | "
            f"{100 * r['hog_found'].mean():.1f}% | {100 * (r['hog_iou'] >= 0.5).mean():.1f}% | "
            f"{np.median(r['hog_iou']):.2f} | {100 * r['swapped'][r['found']].mean():.1f}% | "
            f"{100 * (r['pairs_swapped'][r['found']] > 0).mean():.1f}% | "
            f"{100 * r['pairs_swapped'][r['found']].sum() / (6 * r['found'].sum()):.1f}% |")
        sections += [f"## {name}", "", f"{n} views ({time.perf_counter() - t0:.0f} s).", ""]
        head = ("| group | median px at 256 | PCK 5% | PCK 10% | PCK 5%, all views | "
                "PCK 10%, all views |\n|---|---:|---:|---:|---:|---:|")
        for key, title in (("err_h36m", "(a) no box, against the true H36M joint of the name"),
                           ("err_map", "(b) no box, against the joint map's point"),
                           ("err_box", "(c) true box given, against the joint map's point")):
            sections += [f"{title}:", "", head, *_group_rows(r, key), ""]
    lines += ["## Person boxes", "",
              "| set | views | BlazePose finds | BlazePose IoU >= 0.5 | median IoU | HOG finds | "
              "HOG IoU >= 0.5 | median IoU | BlazePose views all swapped | views with a pair "
              "swapped | pairs swapped |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
              *detect_rows, "", *sections]
    lines += timing_section(args.roots[-1], args.timing_views)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
