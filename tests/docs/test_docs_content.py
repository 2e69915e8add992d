"""What the README and the docs tell a reader exists: commands, settings, routes, rules, links."""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
PAGES = [ROOT / "README.md", ROOT / "bench" / "README.md", ROOT / "tests" / "README.md", *sorted(DOCS.rglob("*.md"))]
PRODUCED = ("frontend/dist", "frontend/node_modules")  # built by `make run`
HISTORY = re.compile(r"session [0-9]|issue [0-9]|teammate|load average", re.I)


def _code(text: str) -> str:
    """The inline code spans and fenced blocks of a Markdown page: where commands are shown."""
    blocks = re.findall(r"```[^\n]*\n(.*?)```", text, re.S)
    rest = re.sub(r"```.*?```", "", text, flags=re.S)
    return "\n".join(blocks + re.findall(r"`([^`\n]+)`", rest))


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_make_targets_exist(page: Path) -> None:
    makefile = (ROOT / "Makefile").read_text()
    for target in set(re.findall(r"\bmake ([a-z][\w-]*)", _code(page.read_text()))):
        assert re.search(rf"^{target}:", makefile, re.M), f"{_rel(page)} shows `make {target}`, not in the Makefile"


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_iters_subcommands_exist(page: Path) -> None:
    from iters.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for cmd in set(re.findall(r"(?:^|[\s/`(])iters ([a-z][\w-]*)", _code(page.read_text()), re.M)):
        assert cmd in sub.choices, f"{_rel(page)} shows `iters {cmd}`, which `iters --help` does not list"


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_scripts_and_modules_exist(page: Path) -> None:
    code = _code(page.read_text())
    for path in set(re.findall(r"\b((?:scripts|bench|tests|docs|data|frontend|backend|worker)/[\w./<>*-]*[\w>*])", code)):
        if "<" in path or "*" in path or path.startswith(PRODUCED):
            continue
        assert (ROOT / path).exists(), f"{_rel(page)} names {path}, which is not in the repository"
    for mod in set(re.findall(r"python3? -m ([\w.]+)", code)):
        if mod in ("json.tool", "venv", "pip"):
            continue
        assert importlib.util.find_spec(mod) is not None, f"{_rel(page)} runs `python -m {mod}`, not importable"


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_no_history_in_the_docs(page: Path) -> None:
    hits = [line.strip()[:100] for line in page.read_text().splitlines() if HISTORY.search(line)]
    assert not hits, f"{_rel(page)} tells history instead of the project as it is: {hits[:3]}"


def test_readme_links_exist() -> None:
    readme = (ROOT / "README.md").read_text()
    for target in re.findall(r"\]\(([^)#:]+)\)", readme):
        assert (ROOT / target).exists(), f"README.md links to a missing file: {target}"


def test_deployer_settings_documented_and_test_hooks_apart() -> None:
    from iters.settings import Settings
    from iters_worker.config import TEST_HOOKS, WorkerSettings

    config = (DOCS / "configuration.md").read_text()
    tests_readme = (ROOT / "tests" / "README.md").read_text()
    for name in [*Settings.model_fields, *WorkerSettings.model_fields]:
        var = f"`ITERS_{name.upper()}`"
        if name in TEST_HOOKS:
            assert f"ITERS_{name.upper()}" in tests_readme, f"document the test hook {var} in tests/README.md"
            assert var not in config, f"{var} is a test hook: keep it out of docs/configuration.md"
        else:
            assert var in config, f"document {var} in docs/configuration.md"


def test_compose_variables_are_documented() -> None:
    compose = (ROOT / "docker-compose.yml").read_text()
    deployment = (DOCS / "deployment.md").read_text()
    for name in set(re.findall(r"\$\{(\w+)", compose)):
        assert f"`{name}`" in deployment, f"{name} (docker-compose.yml) is not in docs/deployment.md"


def test_every_api_route_is_in_the_rest_overview() -> None:
    from iters.api.openapi import schema

    table = (DOCS / "rest-api.md").read_text().split("## ", 1)[0]
    missing = [p for p in schema()["paths"] if f"{p.removeprefix('/api/v1')}`" not in table]
    assert not missing, f"add these routes to docs/rest-api.md's table: {missing}"


def _table_rows(text: str, heading: str) -> list[list[str]]:
    section = text.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = [r.strip().strip("|").split(" | ") for r in section.splitlines() if r.startswith("| ") and "`" in r]
    return [[c.strip() for c in r] for r in rows]


def _parse(env: str, rule: str) -> None:
    from iters.core.envs.registry import get_task
    from iters.core.rules import parse_rule

    task = get_task(env)
    parse_rule(rule, [f.name for f in task.features], task.actions)


def test_rule_examples_parse() -> None:
    rows = _table_rows((DOCS / "concepts" / "rules.md").read_text(), "## Examples")
    assert len(rows) >= 8
    for env, rule, *_ in rows:
        _parse(env, rule.strip("`"))


def test_rule_error_examples_say_what_the_parser_says() -> None:
    from iters.core.rules import RuleError

    rows = _table_rows((DOCS / "concepts" / "rules.md").read_text(), "## Errors say where and what")
    assert len(rows) >= 3
    for env, rule, said in rows:
        with pytest.raises(RuleError) as e:
            _parse(env, rule.strip("`"))
        assert str(e.value).replace("`", "") in said.replace("\\", "").replace("`", ""), (rule, str(e.value))


def test_scripted_feedback_example_uses_the_real_client() -> None:
    from iters.client.rest import ItersClient

    for page in (DOCS / "scripted-feedback.md", ROOT / "README.md"):
        for code in re.findall(r"```python\n(.*?)```", page.read_text(), re.S):
            compile(code, str(page), "exec")
            for method in set(re.findall(r"api\.(\w+)\(", code)):
                assert hasattr(ItersClient, method), f"{_rel(page)} calls ItersClient.{method}, which does not exist"
