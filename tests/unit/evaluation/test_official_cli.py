"""`uhmr eval --official --official-config YAML`: the option reaches the official loader."""

import logging
from pathlib import Path

import pytest
import yaml

from model.cli import build_parser
from model.evaluation import evaluate
from model.training.builders import load_model

EXPERIMENTS = Path(__file__).parents[1] / "official" / "experiments" / "h36m"


def _args(*argv: str):  # type: ignore[no-untyped-def]
    parser, subparsers = build_parser()
    evaluate.add_arguments(subparsers["eval"])
    return parser.parse_args(["eval", *argv])


def test_the_option_is_a_path_and_defaults_to_the_released_presets(tmp_path: Path) -> None:
    common = ("--checkpoint", "x.pth.tar", "--official", "--data", "d", "--out", str(tmp_path))
    assert _args(*common).official_config is None
    args = _args(*common, "--official-config", "experiments/h36m/resnet50_pos.yaml")
    assert args.official_config == Path("experiments/h36m/resnet50_pos.yaml")


def test_a_refused_yaml_ends_the_run_with_its_key_named(tmp_path: Path,
                                                        caplog: pytest.LogCaptureFixture) -> None:
    data = yaml.safe_load((EXPERIMENTS / "resnet50_pos.yaml").read_text())
    data["MODEL"]["BACKBONE"]["NUM_LAYERS"] = 152
    bad = tmp_path / "resnet152.yaml"
    bad.write_text(yaml.safe_dump(data))
    args = _args("--checkpoint", str(tmp_path / "model_best.pth.tar"), "--official",
                 "--official-config", str(bad), "--data", "d", "--out", str(tmp_path / "out"),
                 "--device", "cpu", "--no-progress")
    with caplog.at_level(logging.ERROR):
        assert evaluate.run(args) == 1
    assert "MODEL.BACKBONE.NUM_LAYERS" in caplog.text and "ResNet-152" in caplog.text
    assert not (tmp_path / "out").exists()


def test_an_official_yaml_without_an_official_checkpoint_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="official checkpoint only"):
        load_model(tmp_path / "ours.safetensors", official=False,
                   official_config=EXPERIMENTS / "resnet50_pos.yaml")
