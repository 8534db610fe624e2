"""Evaluation reports: Markdown tables and the error-vs-number-of-views plot (paper's trend).

``results`` maps a dataset name to ``{n_views: {"mpjpe_mm", "pa_mpjpe_mm", "pck", "auc",
"samples", "instances"}}`` as `model.evaluation.evaluate.evaluate_views` returns it; with
refinement (``refined_mpjpe_mm`` and the other ``refined_*`` keys) the tables get a row of the
refined estimate under each of the network's, and the plot a dashed curve.
"""

from pathlib import Path

Results = dict[str, dict[int, dict[str, float]]]

COLUMNS = (  # key, header, format
    ("mpjpe_mm", "MPJPE (mm) ↓", "{:.1f}"),
    ("pa_mpjpe_mm", "PA-MPJPE (mm) ↓", "{:.1f}"),
    ("pck", "PCK@150 (%) ↑", "{:.1f}"),
    ("auc", "AUC (%) ↑", "{:.1f}"),
    ("samples", "samples", "{:.0f}"),
)


def markdown_table(per_views: dict[int, dict[str, float]]) -> str:
    """One row per view count; the last column is MPJPE relative to the fewest views."""
    header = "| views | " + " | ".join(h for _, h, _ in COLUMNS) + " | MPJPE vs 1st row |"
    rule = "|" + "---:|" * (len(COLUMNS) + 2)
    rows = [header, rule]
    first = per_views[min(per_views)]["mpjpe_mm"]
    for n in sorted(per_views):
        m = per_views[n]
        cells = [fmt.format(m[key]) for key, _, fmt in COLUMNS]
        change = 100.0 * (m["mpjpe_mm"] - first) / first
        rows.append(f"| {n} | " + " | ".join(cells) + f" | {change:+.0f}% |")
    return "\n".join(rows) + "\n"


def is_refined(per_views: dict[int, dict[str, float]]) -> bool:
    """Whether these results hold a refined estimate beside the network's."""
    return all("refined_mpjpe_mm" in m for m in per_views.values())


def refined_table(per_views: dict[int, dict[str, float]], label: str = "refined") -> str:
    """The network's row and the refined row per view count, with the keypoints' figures.

    MPJPE is also given relative to the network's at the fewest views; "keypoints" is the
    % of views with keypoints, "refined" the % of views whose camera the fit changed.
    """
    header = ("| views | estimate | MPJPE (mm) ↓ | PA-MPJPE (mm) ↓ | root error (deg, median) ↓ "
              "| PCK@150 (%) ↑ | samples | MPJPE vs network, 1st row | views with keypoints "
              "| views refined | reproj. before / after (px, median) |")
    rows = [header, "|---:|---|" + "---:|" * 9]
    first = per_views[min(per_views)]["mpjpe_mm"]
    for n in sorted(per_views):
        m = per_views[n]
        for prefix, name in (("", "network"), ("refined_", label)):
            cells = [f"{m[prefix + 'mpjpe_mm']:.1f}", f"{m[prefix + 'pa_mpjpe_mm']:.1f}",
                     f"{m.get(prefix + 'root_error_deg_median', float('nan')):.1f}",
                     f"{m[prefix + 'pck']:.1f}", f"{m['samples']:.0f}",
                     f"{m[prefix + 'mpjpe_mm'] / first:.3f}"]
            cells += (["", "", ""] if not prefix else [
                f"{m['keypoint_views']:.0f}%", f"{m['refined_views']:.0f}%",
                f"{m['reproj_before_px']:.1f} / {m['reproj_after_px']:.1f}"])
            rows.append(f"| {n} | {name} | " + " | ".join(cells) + " |")
    text = "\n".join(rows) + "\n"
    errors = [(n, m) for n, m in sorted(per_views.items()) if "keypoint_error_px_median" in m]
    if errors:
        n, m = errors[-1]
        text += (f"\nKeypoints against the true joints they name ({n} views): median "
                 f"{m['keypoint_error_px_median']:.1f} px at a 256 px crop, "
                 f"{m['keypoint_error_over_20px']:.0f}% of the views above 20 px, "
                 f"{m.get('keypoint_swapped_views', float('nan')):.0f}% swapping the body's "
                 "left and right (arms or legs).\n")
    if all(m["keypoint_views"] == 0.0 for m in per_views.values()):
        text += "\nNo view had keypoints: the refined rows are the network's estimate.\n"
    return text


def markdown_report(results: Results, title: str, refined_label: str = "") -> str:
    """A Markdown document with one table per dataset (with the refined rows where present,
    labelled `refined_label`)."""
    parts = [f"# {title}\n"]
    for name, per_views in results.items():
        table = (refined_table(per_views, refined_label or "refined") if is_refined(per_views)
                 else markdown_table(per_views))
        parts.append(f"## {name}\n\n{table}")
    return "\n".join(parts)


def plot_views(results: Results, path: str | Path, title: str = "",
               refined_label: str = "") -> None:
    """MPJPE and PA-MPJPE against the number of views, one line per dataset (PNG); a dashed
    line of the same colour for the refined estimate where present (`refined_label`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
    for ax, (key, label) in zip(axes, (("mpjpe_mm", "MPJPE (mm)"),
                                       ("pa_mpjpe_mm", "PA-MPJPE (mm)")), strict=True):
        for name, per_views in results.items():
            views = sorted(per_views)
            line, = ax.plot(views, [per_views[n][key] for n in views], marker="o", label=name)
            if is_refined(per_views):
                ax.plot(views, [per_views[n]["refined_" + key] for n in views], marker="s",
                        linestyle="--", color=line.get_color(),
                        label=f"{name}, {refined_label or 'refined'}")
        ax.set_xlabel("number of views")
        ax.set_ylabel(label)
        ax.set_xticks(sorted({n for pv in results.values() for n in pv}))
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].legend()
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
