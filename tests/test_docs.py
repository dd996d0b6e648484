"""The pages in docs/ (and README.md, hardware/*.md) against the code they describe.

What a page says that the code also says is checked here, so that a change in one
place either shows up in the docs or fails a test:

- the generated tables (docs/tables.py) are current;
- every ``cosim ...`` command line in the docs parses with the real parser (an example),
  or names only options the command has, with the choices it has (a synopsis);
- the FMU table of docs/fmus.md lists each model's inputs and outputs, the benchmark
  table of docs/benchmark.md every reference and scenario of the experiment;
- every file the docs and the code refer to exists, every link and anchor resolves, and
  nothing cites a document the repository does not carry.
"""
from __future__ import annotations

import importlib.util
import io
import itertools
import re
import shlex
import subprocess
from contextlib import redirect_stderr
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md", ROOT / "hardware" / "README.md",
                                                ROOT / "hardware" / "PROTOCOL.md"]
SKIP_DIRS = {".git", ".venv", "__pycache__", "results", "dist", "build", ".pytest_cache", ".hypothesis", ".mypy_cache",
             "mutants", "systems"}
#: what exists only after a build or a run (never in a clean clone)
GENERATED = ("fmus/dist/", "systems/", "results/")


def _tables():
    spec = importlib.util.spec_from_file_location("docs_tables", ROOT / "docs" / "tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_generated_tables_are_current():
    assert _tables().stale() == [], "run: python docs/tables.py"


# -- command lines --------------------------------------------------------------------------
META = re.compile(r"\[|\.\.\.|\||[A-Z]+\.ssp\b")  # a synopsis's notation: [optional], ..., a|b, SYSTEM.ssp


def _command_lines(text: str) -> list[tuple[str, bool]]:
    """``cosim ...`` in indented code lines (continuations joined) and in inline code, each
    with whether it is an example to run as it stands (an indented line without a
    synopsis's notation; inline code only mentions a command and its options)."""
    out, lines = [], text.splitlines()
    i = 0
    while i < len(lines):
        m = re.match(r"^ {4,}(?:\.venv/bin/)?(cosim\s.*)$", lines[i])
        i += 1
        if not m:
            continue
        command = m.group(1).split("  #")[0].rstrip()
        while i < len(lines) and (command.endswith("\\") or re.match(r"^ {6,}\[", lines[i])):
            command = command.rstrip("\\").rstrip() + " " + lines[i].strip().split("  #")[0]
            i += 1
        command = command.rstrip(" &")
        out.append((command, not META.search(command)))
    out += [(m.group(1), False) for m in re.finditer(r"`(cosim [^`]+)`", text)]
    return out


def _all_commands() -> list[tuple[str, str, bool]]:
    return [(page.relative_to(ROOT).as_posix(), line, example) for page in PAGES
            for line, example in _command_lines(page.read_text())]


def _parser():
    from orchestrator.cli import build_parser

    return build_parser()


def _subparsers(parser) -> dict:
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return action.choices


def test_the_docs_show_every_command():
    shown = {shlex.split(line)[1] for _, line, _ in _all_commands()}
    assert set(_subparsers(_parser())) <= shown


@pytest.mark.parametrize("page, line, example", _all_commands(),
                         ids=lambda x: x if not isinstance(x, str) or len(x) < 60 else x[:57] + "...")
def test_a_command_line_in_the_docs_is_true(page, line, example):
    parser = _parser()
    tokens = shlex.split(line)
    commands = _subparsers(parser)
    assert tokens[1] in commands, f"{page}: `{line}`: there is no command cosim {tokens[1]}"
    if not example:  # a synopsis or a mention: its options exist, with the choices it shows
        sub = commands[tokens[1]]
        options = sub._option_string_actions
        for k, token in enumerate(tokens):
            for name in re.findall(r"(--[a-z][a-z0-9-]*)", token):
                assert name in options, f"{page}: `{line}`: cosim {tokens[1]} has no option {name}"
                action = options[name]
                following = tokens[k + 1].strip("[]") if k + 1 < len(tokens) else ""
                if action.choices and "|" in following and "=" not in following:
                    assert following.split("|") == [str(c) for c in action.choices], (
                        f"{page}: `{line}`: {name} takes {'|'.join(map(str, action.choices))}")
        return
    err = io.StringIO()
    with redirect_stderr(err):
        try:
            parser.parse_args(tokens[1:])
        except SystemExit as exc:
            pytest.fail(f"{page}: `{line}` does not parse: {err.getvalue().strip() or exc}")


# -- tables that mirror the code ----------------------------------------------------------------
def _rows(text: str, header: str) -> list[list[str]]:
    """The body rows of the markdown table whose header row starts with ``header``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip().strip("|").split("|")])
    return rows


def _names(cell: str) -> list[str]:
    return [re.sub(r"\s*\(.*?\)", "", n).strip() for n in cell.split(",") if n.strip() not in ("", "-")]


def test_the_fmu_table_lists_each_models_variables():
    from fmus.models import MODELS

    rows = _rows((ROOT / "docs" / "fmus.md").read_text(), "| FMU | inputs | outputs |")
    assert [r[0] for r in rows] == list(MODELS)
    for identifier, inputs, outputs, _ in rows:
        model = MODELS[identifier]
        assert _names(inputs) == [v.name for v in model.inputs], identifier
        assert _names(outputs) == [v.name for v in model.outputs], identifier


def test_the_benchmark_table_covers_the_experiment():
    from orchestrator.study.experiment import MODES, REFERENCES, SCENARIOS

    text = (ROOT / "docs" / "benchmark.md").read_text()
    header = next(line for line in text.splitlines() if line.startswith("| ref | scenario |"))
    assert [c.strip() for c in header.strip("|").split("|")][2:2 + len(MODES)] == list(MODES)
    rows = _rows(text, "| ref | scenario |")
    shown = [(r[0], r[1].split()[0]) for r in rows]
    assert shown == list(itertools.product(REFERENCES, SCENARIOS)), "measure and add the missing rows"


def test_every_reference_and_scenario_is_described():
    from orchestrator.study import experiment

    assert list(experiment.REFERENCE_TEXT) == list(experiment.REFERENCES)
    assert list(experiment.SCENARIO_TEXT) == list(experiment.SCENARIOS)


# -- references to files --------------------------------------------------------------------------
def _text_files() -> list[Path]:
    """The repository's text files: those git tracks (so that leftovers in a working tree
    do not count), or, without git, every one outside the skipped folders."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
        candidates = [ROOT / name for name in listed.decode().split("\0") if name]
    except (OSError, subprocess.CalledProcessError):
        candidates = list(ROOT.rglob("*"))
    out = []
    for path in candidates:
        rel = path.relative_to(ROOT)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts[:-1]) or not path.is_file():
            continue
        if path.suffix in (".py", ".md", ".toml", ".c", ".txt") or path.name in ("Makefile", "run"):
            out.append(path)
    return out


PATH = re.compile(r"(?<![\w/.-])((?:fmus|orchestrator|hardware|tests|bench|docs|systems|\.ci)/[\w*./<>-]*\w"
                  r"|(?:README|DESIGN|STYLE|MUTATION)\.md|pyproject\.toml)")


def test_every_file_referred_to_exists():
    missing = []
    for path in _text_files():
        for m in PATH.finditer(path.read_text(errors="replace")):
            ref = m.group(1)
            if ref.startswith(GENERATED) or "<" in ref:
                continue
            here = [ROOT / ref, path.parent / ref]
            if not any(list(ROOT.glob(ref)) or p.exists() for p in here):
                missing.append(f"{path.relative_to(ROOT)}: {ref}")
    assert missing == []


def _slug(heading: str) -> str:
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_every_link_and_anchor_resolves():
    broken = []
    for page in PAGES:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"[a-z]+://", target):
                continue
            file, _, anchor = target.partition("#")
            dest = (page.parent / file).resolve() if file else page
            if not dest.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
            elif anchor:
                headings = {_slug(h) for h in re.findall(r"^#+ (.+)$", dest.read_text(), re.M)}
                if anchor not in headings:
                    broken.append(f"{page.relative_to(ROOT)}: {target} (no such heading)")
    assert broken == []
