"""The README and the documentation do what they say.

Every fenced block of README.md, CHANGELOG.md and docs/ is checked: a ``python`` block is run
(in a temporary folder, with `tests/` reachable as in a checkout; a comment
``<!-- docs-test: replace "A" "B" -->`` right above it swaps in tiny settings), and every
command of a ``bash`` block is parsed by the real argument parser of the program it names
(``build_parser()``, or the program's ``main`` stopped right after its ``parse_args``), so
that a copied command never fails on its arguments. Blocks of other languages are shown
text. Also: the README is short and names no retired env id, its links lead somewhere, CI runs
the README's test command, and ``puba-animate --demo`` leaves a checkout clean.
"""

from __future__ import annotations

import argparse
import ast
import configparser
import importlib
import importlib.util
import os
import re
import runpy
import shlex
import subprocess
import sys
import unittest.mock
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").rglob("*.md"))
FILES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *DOCS]
RETIRED_ID = re.compile(r"Puba-(Reach|Track)-v[1-9]")
MARKER = re.compile(r"^\s*<!--\s*docs-test:\s*(.*?)\s*-->\s*$")
FENCE = re.compile(r"^(\s*)```(\S*)\s*$")
#: Programs whose commands are not parsed: installers, version control, file shuffling.
TRIVIAL = {"cd", "cp", "mkdir", "ls", "git", "apt-get", "mkdocs", "rm", "export"}
#: Third-party programs with their own command lines (Ray's `ray start`, `ray job submit`),
#: run by CI's Ray block rather than parsed here.
THIRD_PARTY_PROGRAMS = {"ray"}
#: Third-party modules run with `python -m`, checked by CI rather than here.
THIRD_PARTY_MODULES = {"pytest", "rl_zoo3.train"}
#: Flag names retired for one name per concept (tests/test_cli_names.py), which no command of
#: the docs may use.
RETIRED_FLAGS = {"--model", "--dynamics-model", "--photo", "--dataset", "--output"}


@dataclass
class Block:
    path: Path
    line: int
    lang: str
    code: str
    markers: list[str] = field(default_factory=list)

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def read_blocks(path: Path) -> list[Block]:
    blocks, markers, lines = [], [], path.read_text().splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if m is None:
            marker = MARKER.match(lines[i])
            if marker:
                markers.append(marker.group(1))
            elif lines[i].strip():
                markers = []
            i += 1
            continue
        indent, lang, start = len(m.group(1)), m.group(2), i + 1
        body = []
        i += 1
        while i < len(lines) and not re.match(r"^\s*```\s*$", lines[i]):
            body.append(lines[i][indent:] if lines[i][:indent].strip() == "" else lines[i])
            i += 1
        assert i < len(lines), f"{path.relative_to(ROOT)}:{start}: unclosed code block"
        blocks.append(Block(path, start, lang, "\n".join(body) + "\n", markers))
        markers = []
        i += 1
    return blocks


ALL_BLOCKS = [b for f in FILES for b in read_blocks(f)]
PYTHON = [b for b in ALL_BLOCKS if b.lang == "python"]
SHELL = [b for b in ALL_BLOCKS if b.lang in ("bash", "sh", "shell")]


def test_every_block_names_its_language():
    unnamed = [b.where for b in ALL_BLOCKS if not b.lang]
    assert not unnamed, f"code blocks without a language (python, bash, text, ...): {unnamed}"


# -- Python blocks ----------------------------------------------------------------------------

def _replacements(block: Block) -> str:
    code = block.code
    for marker in block.markers:
        words = shlex.split(marker)
        assert words[:1] == ["replace"] and len(words) == 3, f"{block.where}: bad marker {marker!r}"
        assert words[1] in code, f"{block.where}: {words[1]!r} is not in the block"
        code = code.replace(words[1], words[2])
    return code


@pytest.mark.parametrize("block", PYTHON, ids=[b.where for b in PYTHON])
def test_python_block_runs(block, tmp_path, monkeypatch):
    (tmp_path / "tests").symlink_to(ROOT / "tests")
    monkeypatch.chdir(tmp_path)
    code = compile(_replacements(block), block.where, "exec")
    exec(code, {"__name__": "__main__"})


# -- shell commands ---------------------------------------------------------------------------

def shell_commands(block: Block) -> list[list[str]]:
    """The commands of a shell block: continuation lines joined, comments dropped, `&&`
    chains split."""
    text = re.sub(r"\\\n", " ", block.code)
    commands = []
    for line in text.splitlines():
        words = shlex.split(line, comments=True)
        command: list[str] = []
        for w in words + ["&&"]:
            if w in ("&&", ";", "||"):
                if command:
                    commands.append(command)
                command = []
            else:
                command.append(w)
    return commands


COMMANDS = [(b, c) for b in SHELL for c in shell_commands(b)]


def console_scripts() -> dict[str, str]:
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    lines = cfg["options.entry_points"]["console_scripts"].strip().splitlines()
    return dict((k.strip(), v.strip()) for k, v in (ln.split("=") for ln in lines))


def extras() -> set[str]:
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    return set(cfg["options.extras_require"])


class _Parsed(Exception):
    pass


def _parse_through_main(main, argv: list[str], monkeypatch, *, sys_argv: bool = False) -> None:
    """Run `main` until its first `parse_args`, which parses `argv` and then stops it."""
    real = argparse.ArgumentParser.parse_args

    def parse_args(self, args=None, namespace=None):
        real(self, args, namespace)
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_args)
    try:
        if sys_argv:
            monkeypatch.setattr(sys, "argv", argv)
            main()
        else:
            main(argv)
    except _Parsed:
        return
    raise AssertionError(f"{argv[:2]} never parsed its arguments")


def stub_missing_tools(source: str, monkeypatch) -> None:
    """Stub each top-level package the script `source` imports that this environment lacks
    (CI installs such a tool in a venv of its own), so that only the script's parser runs."""
    stubbed: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
        for name in names:
            parts = name.split(".")
            if parts[0] in stubbed or (parts[0] not in sys.modules and importlib.util.find_spec(parts[0]) is None):
                stubbed.add(parts[0])
                # Every level of a dotted name (`from ray.tune.registry import ...`).
                for i in range(1, len(parts) + 1):
                    monkeypatch.setitem(sys.modules, ".".join(parts[:i]), unittest.mock.MagicMock())


def _parse_script(path: Path, argv: list[str], monkeypatch) -> None:
    assert path.is_file(), f"no such script {path}"
    source = path.read_text()
    if "argparse" not in source:
        assert not argv, f"{path.relative_to(ROOT)} takes no arguments, got {argv}"
        return
    monkeypatch.syspath_prepend(str(path.parent))
    stub_missing_tools(source, monkeypatch)
    _parse_through_main(lambda: runpy.run_path(str(path), run_name="__main__"),
                        [str(path), *argv], monkeypatch, sys_argv=True)


def check_command(words: list[str], monkeypatch) -> None:
    program, argv = words[0], words[1:]
    scripts = console_scripts()
    if program in TRIVIAL or program in THIRD_PARTY_PROGRAMS:
        return
    retired = sorted({w.split("=")[0] for w in argv} & RETIRED_FLAGS)
    assert not retired, f"retired flag names {retired} (see tests/test_cli_names.py)"
    if program == "pip":
        named = re.findall(r"\.\[([^\]]+)\]", " ".join(argv))
        unknown = {e for group in named for e in group.split(",")} - extras()
        assert not unknown, f"no such extra in setup.cfg: {unknown}"
        return
    if program in scripts:
        module, func = scripts[program].split(":")
        mod = importlib.import_module(module)
        if hasattr(mod, "build_parser"):
            mod.build_parser().parse_args(argv)
        else:
            _parse_through_main(getattr(mod, func), argv, monkeypatch)
        return
    assert program == "python", f"unknown program {program!r}"
    if argv[:1] == ["-c"]:
        ast.parse(argv[1])
    elif argv[:1] == ["-m"]:
        module = argv[1]
        if module in THIRD_PARTY_MODULES:
            for arg in argv[2:]:
                if arg.endswith((".yml", ".yaml")):
                    assert (ROOT / arg).is_file(), f"no such file {arg}"
            return
        _parse_through_main(importlib.import_module(module).main, argv[2:], monkeypatch)
    else:
        _parse_script(ROOT / argv[0], argv[1:], monkeypatch)


@pytest.mark.parametrize("block,command", COMMANDS,
                         ids=[f"{b.where}:{c[0]}" for b, c in COMMANDS])
def test_shell_command_parses(block, command, monkeypatch, capsys):
    try:
        check_command(command, monkeypatch)
    except SystemExit as exc:
        err = capsys.readouterr().err
        raise AssertionError(f"{block.where}: {shlex.join(command)}\n{err}") from exc


# -- the README, the site, CI -----------------------------------------------------------------

def test_readme_is_short_and_names_no_retired_id():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 250
    for path in [*FILES, *ROOT.glob("puba_*/**/*.py"), *ROOT.glob("puba_*/**/*.md"),
                 *ROOT.glob("examples/*.py"), *ROOT.glob("benchmarks/*.py")]:
        found = RETIRED_ID.search(path.read_text())
        assert found is None, f"{path.relative_to(ROOT)} names {found.group(0)}"


def test_readme_links_lead_somewhere():
    readme = (ROOT / "README.md").read_text()
    for target in re.findall(r"\]\(([^)\s]+)\)", readme):
        if re.match(r"[a-z]+://", target):
            continue
        path = target.split("#")[0]
        assert (ROOT / path).exists(), f"README links to missing {target}"


def test_readme_quick_start_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    demo = 'pip install torch==2.13.0 && pip install -e . && puba-animate --demo'
    tests = 'pip install torch==2.13.0 && pip install -e ".[test]" && python -m pytest -q'
    assert demo in readme and tests in readme
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    install = ci.index('pip install -e ".[test]"')
    assert ci.index("python -m pytest -q") > install
    assert any("pip install torch==2.13.0" in line for line in ci[:install])


def test_every_page_is_in_the_site_nav():
    import yaml
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())

    def pages(nav):
        for item in nav:
            value = next(iter(item.values())) if isinstance(item, dict) else item
            yield from pages(value) if isinstance(value, list) else [value]

    listed = set(pages(config["nav"]))
    on_disk = {p.relative_to(ROOT / "docs").as_posix() for p in DOCS
               if "snippets" not in p.parts}
    assert on_disk == listed


# -- the demo writes outside the tracked tree -------------------------------------------------

def test_demo_leaves_a_checkout_clean(tmp_path, monkeypatch):
    """`puba-animate --demo` writes puba_demo/ in the current folder, which git ignores, and
    the repository tracks no demo output."""
    from puba_render.cli import main
    if (ROOT / ".git").exists():
        tracked = subprocess.run(["git", "ls-files", "puba_demo"], cwd=ROOT, capture_output=True,
                                 text=True, check=True).stdout
        assert tracked == ""
    repo = tmp_path / "checkout"
    repo.mkdir()
    (repo / ".gitignore").write_text((ROOT / ".gitignore").read_text())
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "init.defaultBranch=main"]
    subprocess.run([*git, "init", "-q"], cwd=repo, check=True)
    subprocess.run([*git, "add", ".gitignore"], cwd=repo, check=True)
    subprocess.run([*git, "commit", "-q", "-m", "x"], cwd=repo, check=True)
    monkeypatch.chdir(repo)
    assert main(["--demo", "--steps", "1"]) == 0
    assert sorted(p.name for p in (repo / "puba_demo").glob("*.mp4")) == \
        ["passive.mp4", "push.mp4", "reach.mp4", "track.mp4"]
    status = subprocess.run(["git", "status", "--porcelain"], cwd=repo, capture_output=True,
                            text=True, check=True).stdout
    assert status == ""
