"""The documentation keeps its promises: every public name has an API page, and every Python block in the docs and
the README runs (or is marked as not run, with a reason).

Code blocks are collected with Sybil's MyST parsers. A ```` ```python ```` block is run as a script, or as a
doctest when it holds ``>>>`` prompts, and its output is then compared. The blocks of one page share a namespace
and run in order, in a temporary working directory. A block that must not run here (it needs Minecraft, a Ray
cluster, or hours) is preceded by ``<!-- skip: next "reason" -->``; a run of blocks goes between
``<!-- skip: start "reason" -->`` and ``<!-- skip: end -->``. Shell, YAML and text blocks are never run.
"""

from __future__ import annotations

import inspect
import os
import re
import subprocess
import sys
import unittest
from pathlib import Path
from typing import Any

import pytest

import sb3_branching

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
API = DOCS / "api"

# every Markdown page of the docs, and the README
DOC_FILES = sorted(p for p in DOCS.rglob("*.md") if "_build" not in p.parts) + [ROOT / "README.md"]
# pages whose blocks take more than ~20 s on one idle core (run with -m slow)
SLOW_PAGES: set[str] = set()
# languages of fenced blocks: python is run; the others are never run (shell sessions, config files, output)
NOT_RUN_LANGUAGES = {"bash", "console", "shell", "text", "yaml", "ini", "cfg", "toml", "json", "csv", "markdown", "rst"}
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})(?P<info>[^\n`]*)$", re.MULTILINE)
SKIP = re.compile(r"<!--\s*skip:\s*(?P<action>\w+)(?P<reason>[^\n]*?)\s*-->")
AUTODOC = re.compile(r"^\.\. (?P<kind>autoclass|autoexception|autofunction|autodata):: (?P<target>\S+)", re.MULTILINE)


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _fenced_blocks(text: str) -> list[tuple[int, str]]:
    """``(line, info string)`` of every fenced block opened in ``text`` (a closing fence is skipped)."""
    blocks, open_fence = [], None
    for match in FENCE.finditer(text):
        fence, info = match["fence"], match["info"].strip()
        if open_fence is None:
            blocks.append((text.count("\n", 0, match.start()) + 1, info))
            open_fence = fence
        elif fence[0] == open_fence[0] and len(fence) >= len(open_fence) and not info:
            open_fence = None
    return blocks


def _api_entries() -> dict[str, list[tuple[str, str]]]:
    """``sb3_branching`` name -> [(page, directive)] of every autodoc directive in ``docs/api/*.rst``."""
    entries: dict[str, list[tuple[str, str]]] = {}
    for page in sorted(API.glob("*.rst")):
        for match in AUTODOC.finditer(page.read_text(encoding="utf-8")):
            module, _, name = match["target"].rpartition(".")
            assert module == "sb3_branching", f"{_rel(page)}: {match['target']} is not a top-level public name"
            entries.setdefault(name, []).append((page.name, match["kind"]))
    return entries


def _expected_directive(obj: Any) -> set[str]:
    if inspect.isclass(obj):
        return {"autoexception", "autoclass"} if issubclass(obj, BaseException) else {"autoclass"}
    if inspect.isfunction(obj):
        return {"autofunction"}
    return {"autodata"}


def test_every_public_name_has_its_own_api_page():
    entries = _api_entries()
    missing = sorted(set(sb3_branching.__all__) - set(entries))
    assert not missing, f"public names of sb3_branching.__all__ without a page in docs/api/: {missing}"
    stale = sorted(set(entries) - set(sb3_branching.__all__))
    assert not stale, f"docs/api/ documents names that are not in sb3_branching.__all__: {stale}"
    for name in sb3_branching.__all__:
        (page, kind), *more = entries[name]
        assert not more, f"{name} is documented more than once in docs/api/: {entries[name]}"
        assert page == f"{name.strip('_')}.rst", f"{name} is documented in docs/api/{page}, expected {name.strip('_')}.rst"
        expected = _expected_directive(getattr(sb3_branching, name))
        assert kind in expected, f"docs/api/{page} documents {name} with {kind}, expected one of {sorted(expected)}"


def test_every_api_page_documents_one_name_and_is_in_the_toctree():
    index = (API / "index.rst").read_text(encoding="utf-8")
    assert re.search(r":glob:\s*\n\s*\n\s*\*\s*$", index), "docs/api/index.rst must list every page (:glob: with *)"
    for page in sorted(API.glob("*.rst")):
        if page.name == "index.rst":
            continue
        directives = AUTODOC.findall(page.read_text(encoding="utf-8"))
        assert len(directives) == 1, f"docs/api/{page.name} has {len(directives)} autodoc directives, expected 1"


def test_classes_pages_list_their_members():
    """Each class page documents the class' own public methods (``:members:``), so parameters of ``pretrain``,
    ``learn`` etc. are in the reference too."""
    for name in sb3_branching.__all__:
        obj = getattr(sb3_branching, name)
        if inspect.isclass(obj) and not issubclass(obj, BaseException):
            text = (API / f"{name}.rst").read_text(encoding="utf-8")
            assert ":members:" in text, f"docs/api/{name}.rst: the autoclass of {name} has no :members: option"


@pytest.mark.parametrize("path", DOC_FILES, ids=_rel)
def test_python_blocks_are_run_or_marked_with_a_reason(path: Path):
    """A block in a language the collector does not know (```py, ```pycon, an empty info string) would silently
    not run; a skip marker without a reason hides why."""
    text = path.read_text(encoding="utf-8")
    for line, info in _fenced_blocks(text):
        language = info.split()[0] if info else ""
        if language.startswith("{"):  # a MyST directive (toctree, include, eval-rst, ...) or a code directive
            if re.fullmatch(r"\{(code-block|code|sourcecode|code-cell)\}", language):
                language = info.split()[1] if len(info.split()) > 1 else ""
            else:
                continue
        assert language == "python" or language in NOT_RUN_LANGUAGES, (
            f"{_rel(path)}:{line}: fenced block with language {language!r}: use ```python (run by tests/test_docs.py)"
            f" or one of {sorted(NOT_RUN_LANGUAGES)} (never run)"
        )
    for match in SKIP.finditer(text):
        line = text.count("\n", 0, match.start()) + 1
        assert match["action"] in ("next", "start", "end"), f"{_rel(path)}:{line}: unknown skip action {match['action']!r}"
        if match["action"] != "end":
            assert re.fullmatch(r'\s+"[^"]+"', match["reason"]), (
                f'{_rel(path)}:{line}: a skipped block needs a reason: <!-- skip: {match["action"]} "why it is not run" -->'
            )


def _close_envs(namespace: dict[str, Any]) -> None:
    """Close the envs a page left open (Doom engines are processes)."""
    import gymnasium as gym
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.vec_env import VecEnv

    for value in list(namespace.values()):
        if isinstance(value, BaseAlgorithm):  # a model built from an env id owns its envs
            value = value.get_env()
        if isinstance(value, (gym.Env, VecEnv)):
            try:
                value.close()
            except Exception:  # a page may have closed it already
                pass


@pytest.mark.parametrize(
    "path", [pytest.param(p, marks=pytest.mark.slow) if _rel(p) in SLOW_PAGES else p for p in DOC_FILES], ids=_rel
)
def test_code_blocks_run(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    try:
        from sybil import Sybil
        from sybil.parsers.myst import PythonCodeBlockParser, SkipParser
    except ImportError as error:  # a missing test dependency must not look like a passing test
        raise AssertionError(f"tests/test_docs.py needs the docs extra: pip install -e '.[docs]' ({error})") from error

    monkeypatch.chdir(tmp_path)  # pages write zips, datasets and logs into the working directory
    document = Sybil(parsers=[PythonCodeBlockParser(), SkipParser()]).parse(path)
    skipped = []
    try:
        for example in document:
            try:
                example.evaluate()
            except unittest.SkipTest as reason:
                skipped.append(f"line {example.line}: {reason}")
    finally:
        _close_envs(document.namespace)
    if skipped:
        print(f"{_rel(path)}: not run: " + "; ".join(skipped))


def test_the_encoding_figure_is_drawn_by_its_script(tmp_path: Path):
    """``docs/_static/img/encoding.png`` is the output of ``docs/figures/encoding.py`` (small enough to commit)."""
    out = tmp_path / "encoding.png"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    run = subprocess.run(
        [sys.executable, str(DOCS / "figures" / "encoding.py"), "--out", str(out)], capture_output=True, text=True, env=env
    )
    assert run.returncode == 0, run.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    committed = DOCS / "_static" / "img" / "encoding.png"
    assert committed.stat().st_size < 100_000, f"{_rel(committed)} is {committed.stat().st_size} bytes, keep it < 100 KB"
    import matplotlib.pyplot as plt
    import numpy as np

    drawn, kept = plt.imread(out), plt.imread(committed)
    assert drawn.shape == kept.shape and float(np.abs(drawn - kept).mean()) < 0.01, (
        f"{_rel(committed)} is not what docs/figures/encoding.py draws now: rerun the script"
    )


def test_readme_keeps_the_test_command_ci_runs():
    """CI runs the test command the README states; the README stays the short entry point."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert re.search(r"^make test\b", readme, re.MULTILINE), "README.md must state the test command: make test"
    assert len(readme.encode()) < 12_000, f"README.md is {len(readme.encode())} bytes: move details into docs/"
    for target in re.findall(r"\]\((docs/[^)#\s]+)", readme):
        assert (ROOT / target).exists(), f"README.md links to {target}, which does not exist"
