"""Fit the evidence of `refinement.views[].consistent` from the rows of `bench/consistency.py`.

A view is judged inconsistent when its held-out residual (``loo22_q75``, the Predictor's) is
above a threshold that its evidence scales (`model.refine.consistency.threshold_scale`):

    q75 > t_n * (d / 60 mm) ** -e_d * ((1 - s) / 1e-3) ** e_s * ((1 - p) / 0.1) ** e_p

with d the disagreement of the view's single-view body with the fused one (``sv_fused_pa``,
`model.inference.disagreement`), s and p BlazePose's pose and person scores (``kp_score``,
``kp_detector_score``). The exponents come from one logistic fit (views of another person 1,
views of requests of one person 0) over the logs of the four, pooled over the requests of 3
and 4 views of the `--train` sets; t_n is the point that flags `--false-alarms` of those sets'
views of one person at n views. Printed: the `RefineConfig` fields, and per set and view count
the share of other-person views over the threshold and of one-person views over it (every view
over counts here; the Predictor flags at most (n - 1) // 2 views a request, so the rows'
``flag``, from a run with the fields set, is the figure of record).

    .venv/bin/python bench/consistency_fit.py rows_a.json rows_b.json rows_c.json rows_u.json \\
        --train a,b
"""

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path

import torch

REFS = (60.0, 1e-3, 0.1)  # the references of the disagreement (mm), 1 - pose, 1 - person score


def features(row: dict) -> list[float] | None:
    """log q75, log d, log(1 - s), log(1 - p) of a row; None where one is missing."""
    need = ("loo22_q75", "sv_fused_pa", "kp_score", "kp_detector_score")
    if any(row.get(k) is None or not math.isfinite(row[k]) for k in need):
        return None
    return [math.log(row["loo22_q75"]), math.log(row["sv_fused_pa"]),
            math.log(max(1e-4, 1.0 - row["kp_score"])),
            math.log(max(1e-4, 1.0 - row["kp_detector_score"]))]


def load(paths: Sequence[Path]) -> dict[str, dict[int, list[tuple[list[float], int]]]]:
    """Per set and view count: (features, other person?) of the judged views with evidence
    (the clean requests' views and the mixed requests' other-person views)."""
    sets: dict[str, dict[int, list[tuple[list[float], int]]]] = {}
    for path in paths:
        for row in json.loads(path.read_text())["rows"]:
            f = features(row)
            if f is None or row["n"] < 3 or (row["kind"] == "mixed" and not row["other"]):
                continue
            sets.setdefault(row["set"], {}).setdefault(row["n"], []).append(
                (f, int(row["other"])))
    return sets


def fit(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Logistic regression weights (F + 1,): F features (N, F) and a bias, labels (N,)."""
    w = torch.zeros(x.shape[1] + 1, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w], max_iter=500)

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(x @ w[:-1] + w[-1], y)
        loss.backward()
        return loss

    opt.step(closure)
    return w.detach()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", type=Path, nargs="+")
    parser.add_argument("--train", required=True, help="comma-separated set names")
    parser.add_argument("--false-alarms", type=float, default=0.02)
    args = parser.parse_args()
    sets = load(args.rows)
    train = args.train.split(",")
    pooled = [r for s in train for n in (3, 4) for r in sets[s][n]]
    w = fit(torch.tensor([f for f, _ in pooled], dtype=torch.float64),
            torch.tensor([o for _, o in pooled], dtype=torch.float64))
    # the decision w . x + w4 > z  <=>  log q75 > log t - sum_i (w_i / w_0) log x_i
    slope = [-(float(w[i]) / float(w[0])) for i in (1, 2, 3)]
    exponents = (-slope[0], slope[1], slope[2])

    def over(f: list[float]) -> float:  # log q75 - the evidence's log factor (clamped)
        log = sum(e * (f[i + 1] - math.log(ref)) for i, (e, ref) in enumerate(
            zip((-exponents[0], exponents[1], exponents[2]), REFS, strict=True)))
        return f[0] - min(max(log, math.log(0.25)), math.log(4.0))

    thresholds = {}
    for n in (3, 4):
        clean = sorted((over(f) for s in train for f, o in sets[s][n] if o == 0), reverse=True)
        thresholds[n] = math.exp(clean[int(args.false_alarms * len(clean))])
    print(f"consistency_thresholds=({thresholds[3]:.3f}, {thresholds[4]:.3f}), "
          f"consistency_disagreement=({exponents[0]:.2f}, {REFS[0]}), "
          f"consistency_pose_score=({exponents[1]:.2f}, {REFS[1]}), "
          f"consistency_detector_score=({exponents[2]:.2f}, {REFS[2]})")
    print("| set | views | other person over the threshold | views of one person over it |")
    print("|---|---:|---:|---:|")
    for s in sorted(sets):
        for n in (3, 4):
            rows = sets[s][n]
            hit = [over(f) > math.log(thresholds[n]) for f, _ in rows]
            other = [h for h, (_, o) in zip(hit, rows, strict=True) if o]
            clean = [h for h, (_, o) in zip(hit, rows, strict=True) if not o]
            print(f"| {s}{' (train)' if s in train else ''} | {n} | "
                  f"{100 * sum(other) / len(other):.1f}% | {100 * sum(clean) / len(clean):.1f}% |")


if __name__ == "__main__":
    main()
