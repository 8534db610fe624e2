"""Evaluation reports: Markdown tables and the error-vs-number-of-views plot (paper's trend).

``results`` maps a dataset name to ``{n_views: {"mpjpe_mm", "pa_mpjpe_mm", "pck", "auc",
"samples", "instances"}}`` as `model.evaluation.evaluate.evaluate_views` returns it.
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


def markdown_report(results: Results, title: str) -> str:
    """A Markdown document with one table per dataset."""
    parts = [f"# {title}\n"]
    for name, per_views in results.items():
        parts.append(f"## {name}\n\n{markdown_table(per_views)}")
    return "\n".join(parts)


def plot_views(results: Results, path: str | Path, title: str = "") -> None:
    """MPJPE and PA-MPJPE against the number of views, one line per dataset (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
    for ax, (key, label) in zip(axes, (("mpjpe_mm", "MPJPE (mm)"),
                                       ("pa_mpjpe_mm", "PA-MPJPE (mm)")), strict=True):
        for name, per_views in results.items():
            views = sorted(per_views)
            ax.plot(views, [per_views[n][key] for n in views], marker="o", label=name)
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
