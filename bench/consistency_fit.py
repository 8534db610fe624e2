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
``flag``, from a run with the fields set, is the figure of record). The rule is evaluated by
`model.refine.consistency.threshold_scale` itself, its clamp included.

    .venv/bin/python bench/consistency_fit.py rows_a.json rows_b.json rows_c.json rows_u.json \\
        --train a,b
"""

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.refine import RefineConfig  # noqa: E402
from model.refine.consistency import threshold_scale  # noqa: E402

REFS = (60.0, 1e-3, 0.1)  # the references of the disagreement (mm), 1 - pose, 1 - person score
SIGNALS = ("loo22_q75", "sv_fused_pa", "kp_score", "kp_detector_score")


def load(paths: Sequence[Path]) -> dict[str, dict[int, tuple[torch.Tensor, torch.Tensor]]]:
    """Per set and view count: the judged views' (q75, d, s, p) (N, 4) float64 and whether
    each is another person's (N,) (the clean requests' views, the mixed requests' other-person
    views; those without every signal left out)."""
    rows: dict[str, dict[int, list[tuple[list[float], bool]]]] = {}
    for path in paths:
        for row in json.loads(path.read_text())["rows"]:
            values = [row.get(k) for k in SIGNALS]
            if (row["n"] < 3 or (row["kind"] == "mixed" and not row["other"])
                    or any(x is None or not math.isfinite(x) for x in values)):
                continue
            rows.setdefault(row["set"], {}).setdefault(row["n"], []).append(
                (values, bool(row["other"])))
    return {s: {n: (torch.tensor([v for v, _ in r], dtype=torch.float64),
                    torch.tensor([o for _, o in r]))
                for n, r in by_n.items()} for s, by_n in rows.items()}


def logs(x: torch.Tensor) -> torch.Tensor:
    """The fit's features (N, 4): log q75, log d, log(1 - s), log(1 - p), as
    `threshold_scale` takes the scores (1 - score clamped at 1e-4)."""
    return torch.stack([x[:, 0].log(), x[:, 1].log(), (1.0 - x[:, 2]).clamp_min(1e-4).log(),
                        (1.0 - x[:, 3]).clamp_min(1e-4).log()], dim=1)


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
    pooled = [sets[s][n] for s in train for n in (3, 4)]
    w = fit(logs(torch.cat([x for x, _ in pooled])),
            torch.cat([o for _, o in pooled]).double())
    # w . x + w4 > z  <=>  log q75 > log t - sum_i (w_i / w_0) x_i: the exponents of the scale
    e = [float(w[i]) / float(w[0]) for i in (1, 2, 3)]
    cfg = RefineConfig(consistency_disagreement=(e[0], REFS[0]),
                       consistency_pose_score=(-e[1], REFS[1]),
                       consistency_detector_score=(-e[2], REFS[2]))

    def ratio(x: torch.Tensor) -> torch.Tensor:  # q75 over the shipped rule's factor
        return x[:, 0] / threshold_scale(x[:, 1], x[:, 2], x[:, 3], cfg)

    thresholds = {}
    for n in (3, 4):
        clean = torch.cat([ratio(x)[~o] for x, o in (sets[s][n] for s in train)])
        ordered = clean.sort(descending=True).values
        thresholds[n] = float(ordered[int(args.false_alarms * len(ordered))])
    print(f"consistency_thresholds=({thresholds[3]:.3f}, {thresholds[4]:.3f}), "
          f"consistency_disagreement=({e[0]:.2f}, {REFS[0]}), "
          f"consistency_pose_score=({-e[1]:.2f}, {REFS[1]}), "
          f"consistency_detector_score=({-e[2]:.2f}, {REFS[2]})")
    print("| set | views | other person over the threshold | views of one person over it |")
    print("|---|---:|---:|---:|")
    for s in sorted(sets):
        for n in (3, 4):
            x, other = sets[s][n]
            hit = ratio(x) > thresholds[n]
            print(f"| {s}{' (train)' if s in train else ''} | {n} | "
                  f"{100 * float(hit[other].double().mean()):.1f}% | "
                  f"{100 * float(hit[~other].double().mean()):.1f}% |")


if __name__ == "__main__":
    main()
