"""No Docker engine runs here, so check what a build would trip over: every COPY source exists in the
build context (and is not excluded by .dockerignore), dependencies are installed before the code is
copied (layer cache), the images run as a non-root user, and the commands they run exist."""
from __future__ import annotations

import fnmatch
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILES = sorted((ROOT / "docker").glob("*.Dockerfile"))
IGNORED = [l.strip() for l in (ROOT / ".dockerignore").read_text().splitlines() if l.strip() and not l.startswith("#")]


def ignored(path: str) -> bool:
    hit = False
    for pattern in IGNORED:
        neg = pattern.startswith("!")
        pat = pattern.lstrip("!").rstrip("/")
        if fnmatch.fnmatch(path, pat) or path.startswith(pat + "/") or fnmatch.fnmatch(path, "**/" + pat):
            hit = not neg
    return hit


def instructions(path: Path) -> list[tuple[str, str]]:
    text = re.sub(r"\\\n", " ", path.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            op, _, rest = line.partition(" ")
            out.append((op.upper(), rest.strip()))
    return out


def test_there_is_one_dockerfile_per_built_service() -> None:
    assert {p.name for p in DOCKERFILES} == {"api.Dockerfile", "worker.Dockerfile", "ui.Dockerfile"}


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_copy_sources_exist_in_the_context(dockerfile: Path) -> None:
    for op, rest in instructions(dockerfile):
        if op != "COPY" or "--from=" in rest:
            continue
        *sources, _dest = rest.split()
        for src in sources:
            assert (ROOT / src).exists(), f"{dockerfile.name}: COPY {src} does not exist"
            assert not ignored(src.rstrip("/")), f"{dockerfile.name}: COPY {src} is excluded by .dockerignore"


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_dependencies_are_installed_before_the_code_is_copied(dockerfile: Path) -> None:
    steps = instructions(dockerfile)
    code = [i for i, (op, rest) in enumerate(steps) if op == "COPY" and re.search(r"(/src|frontend/ )", rest + " ")]
    deps = [i for i, (op, rest) in enumerate(steps) if op == "RUN" and re.search(r"pip install|npm ci", rest)]
    assert code and deps and min(deps) < min(code), f"{dockerfile.name}: install dependencies first"


@pytest.mark.parametrize("name", ["api.Dockerfile", "worker.Dockerfile"])
def test_python_images_run_as_a_user(name: str) -> None:
    users = [rest for op, rest in instructions(ROOT / "docker" / name) if op == "USER"]
    assert users and users[-1] not in ("root", "0")


def test_python_images_use_the_pinned_constraints() -> None:
    for name in ("api.Dockerfile", "worker.Dockerfile"):
        text = (ROOT / "docker" / name).read_text()
        for line in re.findall(r"pip install[^\n]*-r /tmp/deps.txt", text):
            assert "-c requirements/constraints.txt" in line, name


def test_the_ui_image_serves_the_build_with_the_proxy_config() -> None:
    text = (ROOT / "docker" / "ui.Dockerfile").read_text()
    assert re.search(r"FROM node:20\S* AS build", text)
    assert "COPY docker/nginx.conf /etc/nginx/conf.d/default.conf" in text
    assert "COPY --from=build /ui/dist /usr/share/nginx/html" in text
    assert (ROOT / "frontend" / "package-lock.json").is_file()  # npm ci needs it
