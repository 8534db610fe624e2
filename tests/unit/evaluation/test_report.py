from pathlib import Path

from model.config import EvalConfig
from model.evaluation.evaluate import eval_plans, evaluate_views
from model.evaluation.report import markdown_report, plot_views
from model.networks.uhmr import UHMR
from tests.unit.training.fakes import FakeBody, RandomMultiView, tiny_experiment


def test_eval_plans_are_nested_and_skip_short_samples() -> None:
    counts = [1, 4, 8, 3]
    two = {p.index: p.views for p in eval_plans(counts, 2, seed=0)}
    four = {p.index: p.views for p in eval_plans(counts, 4, seed=0)}
    assert sorted(two) == [1, 2, 3] and sorted(four) == [1, 2]
    for index, views in four.items():
        assert views[:2] == two[index]
    assert eval_plans(counts, 2, seed=1) != eval_plans(counts, 2, seed=0)


def test_evaluate_views_reports_every_view_count() -> None:
    data = RandomMultiView(n=6, max_views=3)
    model = UHMR(tiny_experiment().model)
    results = evaluate_views(model, FakeBody(), data, (1, 3, 5), EvalConfig(batch_size=4),
                             progress=False)
    assert sorted(results) == [1, 3]  # no sample has 5 views
    assert results[1]["samples"] == 6 and results[1]["instances"] == 6
    assert results[3]["instances"] == 3 * results[3]["samples"]
    for metrics in results.values():
        assert metrics["mpjpe_mm"] > 0 and 0 <= metrics["pck"] <= 100
    assert model.training  # mode restored


def test_markdown_and_plot(tmp_path: Path) -> None:
    row = {"mpjpe_mm": 100.0, "pa_mpjpe_mm": 50.0, "pck": 80.0, "auc": 40.0, "samples": 10.0,
           "instances": 10.0}
    results = {"test": {1: row, 4: {**row, "mpjpe_mm": 60.0}}}
    text = markdown_report(results, "demo")
    assert "# demo" in text and "## test" in text
    assert "| 4 | 60.0 | 50.0 | 80.0 | 40.0 | 10 | -40% |" in text
    plot_views(results, tmp_path / "views.png", "demo")
    assert (tmp_path / "views.png").read_bytes()[:4] == b"\x89PNG"
