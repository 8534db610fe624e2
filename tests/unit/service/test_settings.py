"""Settings: UHMR_ environment, validation, and docs/service.md's settings table kept complete."""

from pathlib import Path

import pytest
from pydantic import ValidationError

from service.settings import Settings

SERVICE_DOC = Path(__file__).resolve().parents[3] / "docs" / "service.md"


def test_environment_with_prefix(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UHMR_MAX_VIEWS", "4")
    monkeypatch.setenv("UHMR_API_KEYS", " one, two ,")
    monkeypatch.setenv("UHMR_DETECTOR", "none")
    s = Settings()
    assert s.max_views == 4 and s.api_keys == ("one", "two") and s.detector == "none"


def test_inconsistent_settings_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValidationError):
        Settings(checkpoint=tmp_path / "a", official_checkpoint=tmp_path / "b")
    with pytest.raises(ValidationError):
        Settings(max_file_bytes=10, max_request_bytes=5)
    with pytest.raises(ValidationError):
        Settings(max_views=0)


def test_every_setting_is_in_the_service_doc_settings_section() -> None:
    text = SERVICE_DOC.read_text()
    section = text.split("\n## Settings\n", 1)[1].split("\n## ", 1)[0]
    for name in Settings.model_fields:
        assert f"| `UHMR_{name.upper()}` |" in section, name


def test_importing_the_app_builds_no_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    import service.app

    monkeypatch.setenv("UHMR_MAX_VIEWS", "not a number")  # would fail if read at import
    importlib.reload(service.app)
    with pytest.raises(ValidationError):
        service.app.create_app()
