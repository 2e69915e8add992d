"""The documentation site builds with warnings as errors (broken links, pages missing from the nav, a link
to a results file that is not there), and its generated pages come from the code."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MKDOCS = Path(sys.executable).with_name("mkdocs")


def test_site_builds_strict(tmp_path: Path) -> None:
    site = tmp_path / "site"
    p = subprocess.run([str(MKDOCS), "build", "--strict", "--site-dir", str(site)], cwd=ROOT, capture_output=True,
                       text=True, timeout=300, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    rest = (site / "reference" / "rest-api.html").read_text()
    from iters.api.openapi import schema

    for path in schema()["paths"]:
        assert path in rest, f"{path} is missing from the generated REST reference"
    params = (site / "concepts" / "run-parameters.html").read_text()
    from iters.core.params import RunParams

    for name in set(RunParams.model_fields) - {"env"}:  # the environment is chosen, not a parameter
        assert f"<code>{name}</code>" in params, f"run parameter {name} is missing from its generated table"
    assert "iters.core.loop.RunConfig" in (site / "reference" / "python.html").read_text()
    assert (site / "results" / "turnaround.json").is_file()  # results files are part of the site


def test_rest_page_needs_no_torch() -> None:
    """The REST reference is generated from the API's own schema in a process where torch cannot be imported."""
    code = ("import sys; sys.modules['torch'] = None; sys.path.insert(0, 'scripts'); import docs_pages; "
            "from iters.api.openapi import schema; page = docs_pages.rest_api_page(schema()); "
            "assert '/api/v1/runs/{run_id}/iterations/{index}/marks' in page; assert 'torch' not in sys.modules or "
            "sys.modules['torch'] is None; print(len(page))")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert int(p.stdout.split()[-1]) > 10_000
