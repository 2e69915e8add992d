"""The README stays true: every ITERS_* setting is documented, and the files it links to are there
(except the ones other parts produce at test time)."""
from __future__ import annotations

import re
from pathlib import Path

from iters.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()
PRODUCED_LATER = {"bench/README.md"}  # written by `make bench`


def test_every_setting_is_in_the_configuration_reference() -> None:
    from iters_worker.config import WorkerSettings

    reference = README.split("## Configuration reference", 1)[1]
    names = [*Settings.model_fields, *(n for n in WorkerSettings.model_fields if n not in Settings.model_fields)]
    missing = [f"ITERS_{name.upper()}" for name in names if f"`ITERS_{name.upper()}`" not in reference]
    assert not missing, f"document these in README.md's configuration reference: {missing}"


def test_compose_variables_are_documented() -> None:
    compose = (ROOT / "docker-compose.yml").read_text()
    for name in set(re.findall(r"\$\{(\w+)", compose)):
        assert name in README, f"{name} (docker-compose.yml) is not in README.md"


def test_local_links_exist() -> None:
    for target in re.findall(r"\]\(([^)#:]+)\)", README):
        if target not in PRODUCED_LATER:
            assert (ROOT / target).exists(), f"README.md links to a missing file: {target}"


def test_make_targets_in_readme_exist() -> None:
    makefile = (ROOT / "Makefile").read_text()
    for target in set(re.findall(r"`make ([a-z][\w-]*)", README)):
        assert re.search(rf"^{target}:", makefile, re.M), f"README.md mentions `make {target}`"


def test_scripted_feedback_example_matches_its_doc() -> None:
    doc = (ROOT / "docs" / "scripted-feedback.md").read_text().strip()
    block = README.split("<!-- scripted-feedback:start", 1)[1].split("-->", 1)[1]
    block = block.split("<!-- scripted-feedback:end -->", 1)[0].strip()
    assert block == doc, "copy docs/scripted-feedback.md into README.md between the scripted-feedback markers"


def test_scripted_feedback_example_uses_the_real_client() -> None:
    import inspect

    from iters.client.rest import ItersClient

    code = README.split("```python", 1)[1].split("```", 1)[0]
    compile(code, "README.md", "exec")
    for method in set(re.findall(r"api\.(\w+)\(", code)):
        assert hasattr(ItersClient, method), f"README example calls ItersClient.{method}, which does not exist"
    assert "iters simulate --api" in README
    assert "--api" in inspect.getsource(__import__("iters.client.simulate", fromlist=["register"]).register)


def test_every_api_route_is_in_the_readme(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("ITERS_DATABASE_URL", f"sqlite:///{tmp_path / 'x.db'}")
    from iters.api.app import create_app
    from iters.settings import Settings

    paths = create_app(Settings()).openapi()["paths"]
    table = README.split("## REST API", 1)[1].split("###", 1)[0]
    missing = [p for p in paths if f"{p.removeprefix('/api/v1')}`" not in table]
    assert not missing, f"add these routes to README.md's REST API table: {missing}"
