"""The documentation site: examples run, generated pages are current, nothing is orphaned.

`mkdocs build --strict` itself (links, anchors, snippets, API rendering) runs in
scripts/test.sh; these tests cover what a build does not check.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Annotated

import pytest
import typer  # module level: typer resolves the toy app's string annotations here

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
EXAMPLES = sorted((DOCS / "examples").glob("*.py"))


def _cpu_env() -> dict[str, str]:
    # tests are CPU-only: hide any GPU so Warp's preferred device is the CPU
    return {**os.environ, "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "1"}


def _nav_pages(node) -> list[str]:
    if isinstance(node, str):
        return [node] if node.endswith(".md") else []
    if isinstance(node, list):
        return [page for item in node for page in _nav_pages(item)]
    if isinstance(node, dict):
        return [page for value in node.values() for page in _nav_pages(value)]
    return []


def _mkdocs_nav() -> list[str]:
    yaml = pytest.importorskip("yaml")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    return _nav_pages(config["nav"])


def _pages() -> dict[str, str]:
    return {p.relative_to(DOCS).as_posix(): p.read_text() for p in sorted(DOCS.rglob("*.md"))}


# ------------------------------------------------------------------------------ examples


def test_there_are_at_least_three_examples():
    assert len(EXAMPLES) >= 3, [p.name for p in EXAMPLES]


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs(path: Path, tmp_path: Path):
    tree = ast.parse(path.read_text())
    assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body), (
        f"{path.name} has no top-level main()"
    )
    assert "magwarp.kernels" in path.read_text(), f"{path.name} does not use magwarp.kernels"
    # from another folder: an example must not depend on the working directory
    proc = subprocess.run(
        [sys.executable, str(path)],
        cwd=tmp_path,
        env=_cpu_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    output = f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    assert proc.returncode == 0, f"{path.name} failed:\n{output}"


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_is_shown_in_a_page(path: Path):
    include = f'--8<-- "examples/{path.name}"'
    pages = [name for name, text in _pages().items() if include in text]
    assert pages, f"no docs page includes {path.name}: add `{include}` in a code block"


# --------------------------------------------------------------------------------- nav


def test_every_page_is_in_the_nav():
    nav = _mkdocs_nav()
    pages = set(_pages())
    assert sorted(pages - set(nav)) == [], "pages missing from mkdocs.yml nav"
    assert sorted(set(nav) - pages) == [], "nav entries without a page"
    assert len(nav) == len(set(nav)), "a page is listed twice in the nav"


def test_nav_helpers_see_nested_sections():
    nav = [{"Home": "index.md"}, {"A": [{"B": "b.md"}, "c.md", {"D": [{"E": "d/e.md"}]}]}]
    assert _nav_pages(nav) == ["index.md", "b.md", "c.md", "d/e.md"]
    assert _nav_pages([{"Site": "https://example.org"}]) == []


# ------------------------------------------------------------------------- CLI reference


def test_cli_doc_is_current():
    from magwarp.cli.docs import cli_doc_path, cli_markdown

    assert cli_doc_path().read_text() == cli_markdown(), (
        'docs/cli.md is stale: run python -c "from magwarp.cli.docs import write_cli_doc; '
        'write_cli_doc()"'
    )


def test_cli_doc_lists_every_command_and_option():
    import typer.main
    from magwarp.cli.app import _register, app
    from magwarp.cli.docs import cli_markdown

    _register()
    group = typer.main.get_command(app)
    text = cli_markdown()
    for name, cmd in group.commands.items():
        if cmd.hidden:
            continue
        assert f"## `magwarp {name}`" in text
        for param in cmd.params:
            for opt in param.opts:
                if opt.startswith("--") and opt != "--help":
                    assert opt in text, f"{name} {opt}"


def test_cli_markdown_handles_groups_hidden_commands_and_markup(tmp_path: Path):
    import typer
    from magwarp.cli.docs import cli_markdown, write_cli_doc

    toy = typer.Typer()
    sub = typer.Typer(help="Sub commands.")
    toy.add_typer(sub, name="export")

    @toy.callback()
    def _root() -> None:
        """Toy."""

    @toy.command("run")
    def _run(
        out: Annotated[Path, typer.Option(help="Output [m] folder.")],
        worlds: Annotated[int, typer.Option(help="Parallel worlds | a pipe.")] = 16,
    ) -> None:
        """Run it.

        Longer text."""

    @toy.command("secret", hidden=True)
    def _secret() -> None:
        """Hidden."""

    @sub.command("onnx")
    def _onnx(path: Annotated[str, typer.Argument(help="Checkpoint.")]) -> None:
        """Write an ONNX file."""

    text = cli_markdown(toy)
    assert "## `magwarp run`" in text and "## `magwarp export onnx`" in text
    assert "secret" not in text
    assert "[`magwarp export onnx`](#magwarp-export-onnx) | Write an ONNX file. |" in text
    assert "| `--worlds <int>` | Parallel worlds \\| a pipe. | `16` |" in text
    assert "| `--out <path>` | Output \\[m\\] folder. | required |" in text
    assert "`--help`" in text and "| `--help` |" not in text
    assert "Longer text." in text.split("## `magwarp run`")[1]
    assert cli_markdown(toy) == text  # deterministic
    assert write_cli_doc(tmp_path / "cli.md").read_text() == cli_markdown()


# --------------------------------------------------------------------------- kernels API


def test_api_page_documents_every_public_kernel_name():
    import magwarp.kernels as k

    text = (DOCS / "api.md").read_text()
    directives = set(re.findall(r"^::: (\S+)$", text, flags=re.M))
    wanted = {f"kernels.{module}.{name}" for name, module in k._EXPORTS.items()}
    assert sorted(wanted - directives) == [], "exports missing from docs/api.md"
    assert sorted(directives - wanted) == [], "docs/api.md documents names not exported"
    assert set(k.__all__) == set(k._EXPORTS)


# ------------------------------------------------------------------ figures, README, CI


def test_make_doc_figures_runs(tmp_path: Path):
    pytest.importorskip("matplotlib")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_doc_figures.py"), "--out", str(tmp_path)],
        env=_cpu_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    png = tmp_path / "gap_law.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 10_000
    assert str(png) in proc.stdout


def test_committed_figures_exist_and_are_used():
    images = sorted((DOCS / "img").glob("*.png"))
    assert "gap_law.png" in [p.name for p in images]
    text = "\n".join(_pages().values())
    for image in images:
        assert f"img/{image.name}" in text, f"docs/img/{image.name} is used by no page"


def test_getting_started_has_the_readme_commands():
    readme = (ROOT / "README.md").read_text()
    commands = [line.strip() for line in readme.splitlines() if line.startswith("    ")]
    assert len(commands) >= 2
    page = (DOCS / "getting-started.md").read_text()
    for command in commands:
        assert command in page, f"README command missing from getting-started.md: {command}"


def test_ci_script_builds_the_docs_after_installing():
    script = (ROOT / "scripts" / "test.sh").read_text().splitlines()
    install = next(i for i, line in enumerate(script) if '-e ".[all]"' in line)
    build = next(i for i, line in enumerate(script) if "mkdocs build --strict" in line)
    assert build > install
    assert "/site/" in (ROOT / ".gitignore").read_text().splitlines()
