"""The tables in docs/ that come from the code: written here, never by hand.

    python docs/tables.py           # rewrite them in place
    python docs/tables.py --check   # exit 1 if a page is stale (tests/test_docs.py runs this check)

A generated table sits between ``<!-- generated: NAME -->`` and ``<!-- end generated -->``
in its page; :data:`TABLES` says what fills each one:

- ``plant-parameters`` (docs/models.md): every flat parameter of the plant with its
  default, unit, range and meaning, from :class:`fmus.models.plant.PlantParams` (the
  records' :func:`fmus.models.params.param` declarations);
- ``parameter-sets`` (docs/systems.md): the shipped system's parameter sets per
  component, from :func:`orchestrator.study.experiment.parameter_sets` and the
  experiment's descriptions of its references and scenarios.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Callable

DOCS = Path(__file__).resolve().parent
BLOCK = re.compile(r"(<!-- generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end generated -->)", re.S)


def _number(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def plant_parameters() -> str:
    from fmus.models.plant import PlantParams

    rows = ["| parameter | default | unit | range | meaning |", "|---|---|---|---|---|"]
    for name, fp in PlantParams.flat_params().items():
        rows.append(f"| `{name}` | {_number(fp.default)} | {fp.spec.unit} | {fp.spec.range_text()} | "
                    f"{fp.spec.description} |")
    return "\n".join(rows) + "\n"


def _values_text(values: dict) -> str:
    return ", ".join(f"{k} = {_number(v)}" for k, v in values.items())


def parameter_sets() -> str:
    from orchestrator.study import experiment

    texts = {"trajectory": experiment.REFERENCE_TEXT, "plant": experiment.SCENARIO_TEXT}
    rows = ["| component | parameter set | what it sets |", "|---|---|---|"]
    for component, sets in experiment.parameter_sets().items():
        for k, (name, values) in enumerate(sets):
            what = texts[component][name] if component in texts else _values_text(values)
            label = f"`{name}` (default)" if k == 0 else f"`{name}`"
            if k == 0:
                what = f"every parameter at its default{'; ' if what else ''}{what}"
            rows.append(f"| {component} | {label} | {what} |")
    return "\n".join(rows) + "\n"


#: page -> generated table -> what writes it
TABLES: dict[str, dict[str, Callable[[], str]]] = {
    "models.md": {"plant-parameters": plant_parameters},
    "systems.md": {"parameter-sets": parameter_sets},
}


def render(page: str, text: str) -> str:
    """The page's text with each of its generated tables written again."""
    wanted = TABLES[page]
    found = set()

    def fill(m: re.Match) -> str:
        name = m.group("name")
        if name not in wanted:
            raise KeyError(f"docs/{page}: no generator for the table {name!r}; known: {', '.join(wanted)}")
        found.add(name)
        return m.group(1) + wanted[name]() + m.group(4)

    out = BLOCK.sub(fill, text)
    missing = set(wanted) - found
    if missing:
        raise KeyError(f"docs/{page} has no block <!-- generated: {sorted(missing)[0]} -->")
    return out


def stale() -> list[str]:
    """The pages whose generated tables differ from what the code gives now."""
    return [page for page in TABLES if render(page, (DOCS / page).read_text()) != (DOCS / page).read_text()]


def main(argv: list[str]) -> int:
    if argv == ["--check"]:
        pages = stale()
        for page in pages:
            print(f"docs/{page}: a generated table is stale; run: python docs/tables.py", file=sys.stderr)
        return 1 if pages else 0
    if argv:
        print("usage: python docs/tables.py [--check]", file=sys.stderr)
        return 2
    for page in TABLES:
        path = DOCS / page
        text = path.read_text()
        try:
            new = render(page, text)
        except KeyError as exc:
            print(f"docs/tables.py: error: {exc.args[0]}", file=sys.stderr)
            return 2
        if new != text:
            path.write_text(new)
            print(f"wrote docs/{page}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(DOCS.parent))
    sys.exit(main(sys.argv[1:]))
