"""Tables of `bench/results/consistency.md` from the rows of `bench/consistency.py`.

For each signal (a row field, higher = less consistent), set and view count: the threshold
that flags at most 2% of the views of requests of one person (``clean``), and the share of the
other person's views (``other``) above it. ``--train NAME``: the threshold is taken from that
set and applied to the others as well (their false alarms given). Combinations: a logistic fit
on the train set's views (clean 0, other 1) over the logs of a few signals, evaluated on the
other sets with the threshold from the train set's clean views.

    .venv/bin/python bench/consistency_report.py data/consist_rows_*.json --train a
"""

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

FALSE_ALARMS = 0.02


def threshold(clean: Sequence[float], share: float = FALSE_ALARMS) -> float:
    """The smallest value with at most `share` of `clean` above it."""
    ordered = sorted(clean, reverse=True)
    allowed = int(math.floor(share * len(ordered)))
    return ordered[allowed] if allowed < len(ordered) else -math.inf


def rate(values: Sequence[float], thr: float) -> float:
    return 100.0 * sum(v > thr for v in values) / max(len(values), 1)


def values(rows: Sequence[dict[str, Any]], key: str) -> list[float]:
    return [float(r.get(key, math.inf)) for r in rows]


def split(rows: list[dict[str, Any]], name: str, n: int
          ) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[dict[str, Any]]]:
    """Clean requests' views, the other person's views, mixed requests' other views."""
    mine = [r for r in rows if r["set"] == name and r["n"] == n]
    return ([r for r in mine if r["kind"] == "clean"], [r for r in mine if r["other"]],
            [r for r in mine if r["kind"] == "mixed" and not r["other"]])


def relative(rows: list[dict[str, Any]], key: str) -> None:
    """Add ``key/med``: each view's `key` over the median of its request's views' (the
    request: set, n, kind, sample)."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["set"], r["n"], r["kind"], r["sample"]), []).append(r)
    for group in groups.values():
        vals = sorted(float(r.get(key, math.nan)) for r in group)
        med = vals[len(vals) // 2] if len(vals) % 2 else 0.5 * (vals[len(vals) // 2 - 1]
                                                                 + vals[len(vals) // 2])
        for r in group:
            r[f"{key}/med"] = float(r.get(key, math.nan)) / max(med, 1e-9)


FEATURES = {
    "logit: loo22_q75 + sv_loo_pa": ["loo22_q75", "sv_loo_pa"],
    "logit: loo22_q75 + self4_q75": ["loo22_q75", "self4_q75"],
    "logit: loo44_q75 + sv_others_pa": ["loo44_q75", "sv_others_pa"],
    "logit: loo44_q75 + sv_loo_pa": ["loo44_q75", "sv_loo_pa"],
    "logit: loo44 q50/q75/q90 + sv pa/betas": ["loo44_q50", "loo44_q75", "loo44_q90",
                                               "sv_others_pa", "sv_loo_pa",
                                               "sv_others_betas"],
    "logit: joint_q75 + sv_others_pa": ["joint_q75", "sv_others_pa"],
}


def design(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> torch.Tensor:
    x = torch.tensor([[math.log(max(float(r.get(k, 1e-6)), 1e-6)) for k in keys] for r in rows],
                     dtype=torch.float64)
    return torch.cat([x, torch.ones(len(rows), 1, dtype=torch.float64)], dim=1)


def logistic(x: torch.Tensor, y: torch.Tensor, l2: float = 1e-3) -> torch.Tensor:
    """Weights of a logistic regression (Newton's method, a little L2)."""
    w = torch.zeros(x.shape[1], dtype=torch.float64)
    for _ in range(50):
        p = torch.sigmoid(x @ w)
        grad = x.T @ (p - y) / len(y) + l2 * w
        hess = (x.T * (p * (1 - p))) @ x / len(y) + l2 * torch.eye(len(w), dtype=w.dtype)
        w = w - torch.linalg.solve(hess, grad)
    return w


def table(rows: list[dict[str, Any]], signals: Sequence[str], sets: Sequence[str],
          views: Sequence[int], train: str | None) -> list[str]:
    lines = ["| signal | " + " | ".join(f"{s} {n}v" for s in sets for n in views) + " |",
             "|---|" + "---:|" * (len(sets) * len(views))]
    for key in signals:
        cells = []
        for s in sets:
            for n in views:
                clean, other, _ = split(rows, s, n)
                if train is None or s == train:
                    thr = threshold(values(clean, key))
                    cells.append(f"{rate(values(other, key), thr):.0f}")
                else:
                    tclean, _, _ = split(rows, train, n)
                    thr = threshold(values(tclean, key))
                    cells.append(f"{rate(values(other, key), thr):.0f} "
                                 f"({rate(values(clean, key), thr):.1f})")
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", type=Path, nargs="+")
    parser.add_argument("--train", default=None, help="the set thresholds and fits come from")
    parser.add_argument("--signals", nargs="*", default=None)
    args = parser.parse_args(argv)
    rows: list[dict[str, Any]] = []
    for path in args.rows:
        rows += json.loads(path.read_text())["rows"]
    sets = sorted({r["set"] for r in rows}, key=lambda s: (s != args.train, s))
    views = sorted({r["n"] for r in rows})
    for key in ("loo44_q75", "sv_others_pa", "sv_loo_pa", "joint_q75"):
        relative(rows, key)
    signals = args.signals or sorted(k for k in rows[0] if k.startswith(
        ("joint_", "loo", "cold_", "sv_")) and not k.endswith("_ms"))
    for name, keys in FEATURES.items():
        train = [r for r in rows if r["set"] == args.train and (r["kind"] == "clean"
                                                                or r["other"])]
        if not train:
            continue
        by_n = {}
        for n in views:
            part = [r for r in train if r["n"] == n]
            y = torch.tensor([float(r["other"]) for r in part], dtype=torch.float64)
            by_n[n] = logistic(design(part, keys), y)
        for r in rows:
            r[name] = float(design([r], keys)[0] @ by_n[r["n"]])
        signals.append(name)
    print(f"Catch rate (%) of the other person's view at <= {100 * FALSE_ALARMS:.0f}% false "
          f"alarms on requests of one person" + (f"; threshold from set {args.train}, its "
                                                 f"false alarms on the others in brackets"
                                                 if args.train else "") + "\n")
    print("\n".join(table(rows, signals, sets, views, args.train)))
    print("\nViews judged (clean / other person's) per set and view count: " + ", ".join(
        f"{s} {n}v {len(split(rows, s, n)[0])}/{len(split(rows, s, n)[1])}"
        for s in sets for n in views))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
