"""One name for each concept across the command-line tools, and help for every flag.

Every console script of setup.cfg (and the scripts in benchmarks/ and examples/ that take
arguments) has its parser built here; the rules below then hold for all of them:

- the dynamics model file is ``--model-path`` (never ``--model`` or ``--dynamics-model``);
- the photo is a positional argument (never ``--photo``);
- the output is ``-o/--out`` (``-o`` means nothing else);
- a dataset is ``--data`` (never a positional ``dir``, never ``--dataset``);
- ``--threads`` says which threads it sets (torch's, or BLAS/MuJoCo/OpenCV/numba);
- the pose detector's extra is called the ``detect`` extra;
- every flag has a help text, and ``--help`` has no broken line;
- a console script takes no abbreviated flags, so that a retired name (``--model``) is refused
  rather than read as a prefix of its successor (``--model-path``).
"""

from __future__ import annotations

import argparse
import configparser
import importlib
import re
import runpy
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Old names of one concept, with the name to use instead.
RETIRED = {"--model": "--model-path", "--dynamics-model": "--model-path", "--photo": "PHOTO",
           "--dataset": "--data", "--output": "--out", "--output-dir": "--out"}
#: Words that say which threads a --threads flag sets.
THREAD_KINDS = ("torch", "BLAS", "MuJoCo", "OpenCV", "numba", "cv2")
#: The renderer's photo benchmarks have their own owner and conventions.
SKIP_PREFIX = "photo_"


def console_scripts() -> dict[str, str]:
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    lines = cfg["options.entry_points"]["console_scripts"].strip().splitlines()
    return dict((k.strip(), v.strip()) for k, v in (ln.split("=") for ln in lines))


class _Built(Exception):
    def __init__(self, parser):
        self.parser = parser


def _capture(run, monkeypatch) -> argparse.ArgumentParser | None:
    """The parser that `run` parses its arguments with (its first `parse_args`)."""
    def parse_args(self, args=None, namespace=None):
        raise _Built(self)

    def parse_known_args(self, args=None, namespace=None):
        raise _Built(self)

    with monkeypatch.context() as m:
        m.setattr(argparse.ArgumentParser, "parse_args", parse_args)
        m.setattr(argparse.ArgumentParser, "parse_known_args", parse_known_args)
        try:
            run()
        except _Built as built:
            return built.parser
    return None


def script_parser(name: str, monkeypatch) -> argparse.ArgumentParser:
    module, func = console_scripts()[name].split(":")
    mod = importlib.import_module(module)
    if hasattr(mod, "build_parser"):
        return mod.build_parser()
    parser = _capture(lambda: getattr(mod, func)([]), monkeypatch)
    assert parser is not None, f"{name} never parsed its arguments"
    return parser


def file_parser(path: Path, monkeypatch) -> argparse.ArgumentParser | None:
    from test_docs import stub_missing_tools  # a tool CI installs in a venv of its own
    monkeypatch.syspath_prepend(str(path.parent))
    monkeypatch.setattr(sys, "argv", [str(path)])
    stub_missing_tools(path.read_text(), monkeypatch)
    return _capture(lambda: runpy.run_path(str(path), run_name="__main__"), monkeypatch)


def all_parsers(parser: argparse.ArgumentParser, name: str):
    """`parser` and each of its subcommands' parsers, with a name for messages."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, p in action.choices.items():
                yield from all_parsers(p, f"{name} {sub}")


def check_names(parser: argparse.ArgumentParser, name: str) -> list[str]:
    problems = []
    for where, p in all_parsers(parser, name):
        flags = {s for a in p._actions for s in a.option_strings}
        for old, new in RETIRED.items():
            if old in flags:
                problems.append(f"{where}: {old} (use {new})")
        if "-o" in flags or "--out" in flags:
            out = [a for a in p._actions if "--out" in a.option_strings]
            if not out or "-o" not in out[0].option_strings:
                problems.append(f"{where}: the output is -o/--out")
        for a in p._actions:
            if not a.option_strings and a.dest in ("dir", "data", "dataset", "photo_pos"):
                problems.append(f"{where}: positional {a.dest!r} (a dataset is --data)")
            if "--threads" in a.option_strings and not any(
                    k in (a.help or "") for k in THREAD_KINDS):
                problems.append(f"{where}: --threads does not say which threads it sets")
            text = a.help or ""
            if re.search(r"(detector|mediapipe|pose|optional) extra", text):
                problems.append(f"{where}: {a.dest}: call it the detect extra: {text!r}")
    return problems


def check_help(parser: argparse.ArgumentParser, name: str) -> list[str]:
    problems = []
    for where, p in all_parsers(parser, name):
        for a in p._actions:
            if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            if not (a.help or "").strip() or a.help == argparse.SUPPRESS:
                problems.append(f"{where}: {'/'.join(a.option_strings) or a.dest} has no help")
        for line in p.format_help().splitlines():
            if re.search(r"\S {4,}--\w", line):
                problems.append(f"{where}: broken help line {line.strip()!r}")
    return problems


SCRIPTS = sorted(console_scripts())


@pytest.mark.parametrize("name", SCRIPTS)
def test_console_script_uses_the_shared_names(name, monkeypatch):
    problems = check_names(script_parser(name, monkeypatch), name)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("name", SCRIPTS)
def test_console_script_refuses_abbreviations(name, monkeypatch):
    loose = [where for where, p in all_parsers(script_parser(name, monkeypatch), name)
             if p.allow_abbrev]
    assert not loose, f"parsers that read a prefix of a flag as the flag: {loose}"


def test_a_retired_name_is_refused(capsys):
    from puba_env.dynamics.cli import build_parser
    with pytest.raises(SystemExit):
        build_parser().parse_args(["info", "--model", "m.pt"])
    assert "required: --model-path" in capsys.readouterr().err


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_flag_has_help(name, monkeypatch):
    problems = check_help(script_parser(name, monkeypatch), name)
    assert not problems, "\n".join(problems)


FILES = sorted(p for p in [*ROOT.glob("benchmarks/*.py"), *ROOT.glob("examples/*.py")]
               if "argparse" in p.read_text() and not p.name.startswith(SKIP_PREFIX))


@pytest.mark.parametrize("path", FILES, ids=[p.relative_to(ROOT).as_posix() for p in FILES])
def test_scripts_use_the_shared_names(path, monkeypatch):
    parser = file_parser(path, monkeypatch)
    assert parser is not None, f"{path.name} never parsed its arguments"
    name = path.relative_to(ROOT).as_posix()
    problems = check_names(parser, name) + check_help(parser, name)
    assert not problems, "\n".join(problems)


def test_the_rules_catch_a_retired_name():
    p = argparse.ArgumentParser()
    p.add_argument("--model", help="x")
    p.add_argument("-o", help="x")
    p.add_argument("--threads", help="threads")
    p.add_argument("--seed")
    problems = check_names(p, "p") + check_help(p, "p")
    assert len(problems) == 4, problems
