"""Every repository path and every `cosim ...` command that the README and docs/ name exists:
a path names a file or folder of the repository, a test file named alone exists under tests/, a
relative link points at a file, and a command parses with the CLI's own argparse parser."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").rglob("*.md")])
#: a backticked name that starts with one of these is a path in the repository
REPO_DIRS = ("tests/", "docs/", "cosim/", "ihmpc_fmu/", "plant_fmu/", "benchmarks/", "fmukit/", ".ci/")
REPO_FILES = ("pyproject.toml", "README.md", "mkdocs.yml")
#: text that marks a placeholder or a pattern, not a file
PLACEHOLDER = re.compile(r"[<>*{}$]|\.\.\.|\bN\b|\[|\]")

CODE = re.compile(r"`([^`\n]+)`")
LINK = re.compile(r"\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def _inline_code(text: str) -> list[str]:
    return CODE.findall(FENCE.sub("", text))


def _paths_in(token: str) -> list[str]:
    """The repository paths in a backticked name or command (`python benchmarks/x.py --out D`)."""
    found = []
    for word in token.split():
        word = word.split("::")[0].rstrip(".,:;)")
        if not PLACEHOLDER.search(word) and (word.startswith(REPO_DIRS) or word in REPO_FILES):
            found.append(word)
    return found


def _modules_in(text: str) -> list[str]:
    return re.findall(r"python3? -m ([a-zA-Z_][\w.]*)", text)


def _test_file_of(token: str) -> str | None:
    m = re.fullmatch(r"(test_\w+\.py)(::\w+)?", token.strip())
    return m.group(1) if m else None


def referenced_paths() -> list[tuple[str, str]]:
    found = []
    for doc in DOCS:
        text = doc.read_text()
        for token in _inline_code(text) + [body for _, body in FENCE.findall(text)]:
            found += [(doc.relative_to(ROOT).as_posix(), p) for p in _paths_in(token)]
    return found


def test_every_python_module_run_with_dash_m_exists():
    import importlib.util

    missing = []
    for doc in DOCS:
        for module in _modules_in(doc.read_text()):
            if module in ("venv", "pip", "pytest") or importlib.util.find_spec(module) is not None:
                continue
            missing.append(f"{doc.relative_to(ROOT).as_posix()}: python -m {module}")
    assert not missing, "modules the docs run that do not exist:\n" + "\n".join(missing)


def test_every_named_repository_path_exists():
    missing = [(doc, p) for doc, p in referenced_paths() if not (ROOT / p).exists()]
    assert not missing, "paths named in the docs that are not in the repository:\n" + "\n".join(
        f"  {doc}: {p}" for doc, p in missing)


def test_every_test_file_named_alone_exists_under_tests():
    tests = {p.name for p in (ROOT / "tests").rglob("test_*.py")}
    missing = []
    for doc in DOCS:
        for token in _inline_code(doc.read_text()):
            name = _test_file_of(token)
            if name and name not in tests:
                missing.append((doc.relative_to(ROOT).as_posix(), name))
    assert not missing, "test files named in the docs that do not exist:\n" + "\n".join(
        f"  {doc}: {p}" for doc, p in missing)


def test_every_relative_link_points_at_a_file():
    missing = []
    for doc in DOCS:
        for target in LINK.findall(doc.read_text()):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = target.split("#")[0]
            if path and not (doc.parent / path).exists():
                missing.append((doc.relative_to(ROOT).as_posix(), target))
    assert not missing, "links to files that do not exist:\n" + "\n".join(f"  {d}: {t}" for d, t in missing)


def _clean(c: str) -> str:
    c = c.split(" #")[0].strip()
    return re.sub(r"^(\.venv/bin/|nice -n \d+ )+", "", c)


def _commands(text: str) -> list[str]:
    """Whole `cosim ...` commands: the lines of shell code blocks, with their continuations."""
    cmds = []
    for lang, body in FENCE.findall(text):
        if lang not in ("sh", "bash", "shell", "console", ""):
            continue
        body = re.sub(r"\\\n\s*", " ", body)
        for line in body.splitlines():
            for part in re.split(r"\s*(?:&&|;|\|\||&(?!\S))\s*", line.strip().removeprefix("$ ")):
                c = _clean(part)
                if c.startswith("cosim ") and not PLACEHOLDER.search(c):
                    cmds.append(c)
    return cmds


def _mentions(text: str) -> list[str]:
    """`cosim SUBCOMMAND --option ...` named in running text (a subcommand and its options, maybe
    without their values)."""
    return [c for c in map(_clean, _inline_code(text)) if re.match(r"cosim [a-z]+( |$)", c)]


def named_commands() -> list[tuple[str, str]]:
    return [(doc.relative_to(ROOT).as_posix(), c) for doc in DOCS for c in _commands(doc.read_text())]


def named_mentions() -> list[tuple[str, str]]:
    return [(doc.relative_to(ROOT).as_posix(), c) for doc in DOCS for c in _mentions(doc.read_text())]


def test_the_docs_name_commands():
    """The checker finds the README's commands (a parser that finds none checks nothing)."""
    readme = [c for doc, c in named_commands() if doc == "README.md"]
    assert any(c.startswith("cosim run") for c in readme), readme
    assert any(c.startswith("cosim bridge") for c in readme), readme


@pytest.mark.parametrize(("doc", "command"), named_commands())
def test_every_command_of_a_code_block_parses(doc, command, capsys):
    from cosim.cli import parser

    try:
        parser().parse_args(shlex.split(command)[1:])
    except SystemExit as e:
        if e.code == 0:  # --version, --help: argparse prints and exits 0
            return
        err = capsys.readouterr().err.strip().splitlines()
        pytest.fail(f"{doc}: `{command}` does not parse: {err[-1] if err else e}")


def test_every_subcommand_and_option_named_in_the_text_exists():
    from cosim.cli import parser

    subs = next(a for a in parser()._actions if a.dest == "command").choices
    wrong = []
    for doc, mention in named_mentions():
        words = mention.replace("[", " ").replace("]", " ").split()
        sub, name, rest = subs.get(words[1]), words[1], words[2:]
        if sub is None:
            wrong.append(f"{doc}: `{mention}`: no subcommand {words[1]!r}")
            continue
        nested = [a for a in sub._actions if a.choices and not a.option_strings and isinstance(a.choices, dict)]
        if nested and rest and rest[0] in nested[0].choices:  # cosim study domain
            sub, name, rest = nested[0].choices[rest[0]], f"{name} {rest[0]}", rest[1:]
        options = sub._option_string_actions
        wrong += [f"{doc}: `{mention}`: cosim {name} has no option {w}" for w in rest
                  if w.startswith("-") and w.split("=")[0] not in options]
    assert not wrong, "\n".join(wrong)


def test_the_generated_reference_pages_are_current():
    """docs/reference/variables.md and cli.md are what `python docs/generate.py` writes from the
    variable tables and the CLI parser: a variable or option added without regenerating fails."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("docs_generate", ROOT / "docs" / "generate.py")
    generate = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(generate)
    stale = [p.relative_to(ROOT).as_posix() for p, text in generate.pages().items()
             if not p.is_file() or p.read_text() != text]
    assert not stale, f"stale generated pages: {', '.join(stale)}; run `python docs/generate.py`"


def test_the_site_lists_every_page_and_the_docs_extra_names_its_tools():
    import tomllib

    nav = (ROOT / "mkdocs.yml").read_text()
    pages = sorted(p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md"))
    missing = [p for p in pages if f": {p}" not in nav]
    assert not missing, f"pages not in mkdocs.yml's nav: {missing}"
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]["docs"]
    assert any(d.startswith("mkdocs") for d in extra) and any(d.startswith("mkdocstrings") for d in extra)
