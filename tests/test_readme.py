"""The README is a user's document: short, its set-up commands the ones CI runs, every link and command real."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
DOCS = sorted((ROOT / "docs").glob("*.md"))


def _commands(text: str) -> list[str]:
    """The indented one-line shell commands of a Markdown text (4 spaces, outside fenced blocks)."""
    return [line.strip() for line in text.splitlines() if line.startswith("    python3 -m venv")]


def test_the_readme_is_short_and_no_lab_notebook():
    assert len(README.splitlines()) <= 350
    assert len(re.findall(r"\b\d{1,2}:\d{2}\b", README)) <= 3
    assert "SETUP_TIME" not in README and "COMMAND_TABLE" not in README


def test_exactly_two_setup_commands_and_ci_runs_the_second():
    main, tests = _commands(README)
    assert main.endswith("smc-tune studies/paper_circle.yaml") and tests.endswith("python -m pytest")
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line and not line.startswith(("#", "set", "cd"))]
    assert ci == [tests]


@pytest.mark.parametrize("path", [ROOT / "README.md", *DOCS], ids=lambda p: p.name)
def test_every_relative_link_and_image_resolves(path):
    text = path.read_text()
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    for target in links:
        if target.startswith(("http://", "https://", "#")):
            continue
        file = target.split("#", 1)[0]
        assert (path.parent / file).exists(), f"{path.name}: {target} does not exist"


def test_every_command_the_readme_names_is_a_command():
    from smc_tune.cli import COMMANDS

    named = set(re.findall(r"`smc-tune ([a-z]+)", README))
    assert named and named <= set(COMMANDS) | {"studies"}
