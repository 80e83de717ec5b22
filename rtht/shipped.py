"""The files rtht ships beside its code: scenarios, ground motions, sweeps and examples.

They are package data of ``sims`` (pyproject.toml), so a wheel installs them where an editable
install has them and their relative paths (a scenario's ``../motions/...``) still hold. Finding
them imports neither ``sims`` nor a backend: ``rtht scenarios`` costs a YAML parse a file.
"""

from __future__ import annotations

import difflib
import importlib.util
from dataclasses import dataclass
from pathlib import Path

from rtht.yamlsafe import ConfigError, load_yaml

# Where the shipped scenarios are, under the sims package: (folder, name prefix). A name is the
# file's path from its folder without ".yaml", so names stay unique and say where a file is.
SCENARIO_FOLDERS = (
    ("scenarios", ""),
    ("scenarios/benchmark", "benchmark/"),
    ("examples", "examples/"),
)


@dataclass(frozen=True)
class Shipped:
    """One shipped scenario: the name ``rtht sim NAME`` takes, its file, its description."""

    name: str
    path: Path
    description: str


def data_root() -> Path:
    """The installed ``sims`` package's folder (found, not imported)."""
    spec = importlib.util.find_spec("sims")
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError("the sims package is not installed: no shipped files")
    return Path(next(iter(spec.submodule_search_locations)))


def scenario_files() -> dict[str, Path]:
    """Every shipped scenario by name, in listing order (folder, then name)."""
    root = data_root()
    found: dict[str, Path] = {}
    for folder, prefix in SCENARIO_FOLDERS:
        for path in sorted((root / folder).glob("*.yaml"), key=lambda p: p.stem):
            found[prefix + path.stem] = path
    return found


def description(path: Path) -> str:
    """The test's one-line description, as the file gives it (empty if it gives none)."""
    try:
        data = load_yaml(path)
    except ConfigError as exc:
        return f"(cannot read: {exc})"
    test = data.get("test")
    text = test.get("description", "") if isinstance(test, dict) else ""
    return " ".join(str(text).split())


def scenarios() -> list[Shipped]:
    """The shipped scenarios with their descriptions, for ``rtht scenarios``."""
    return [Shipped(name, path, description(path)) for name, path in scenario_files().items()]


def near_names(name: str, names: list[str], n: int = 5) -> list[str]:
    """Names containing ``name``, then the closest spellings; at most ``n``."""
    within = [x for x in names if name and name in x]
    close = difflib.get_close_matches(name, names, n=n, cutoff=0.5)
    return list(dict.fromkeys(within + close))[:n]


def resolve_scenario(arg: str) -> str:
    """The scenario file ``rtht sim ARG`` runs: ARG itself if it exists (a path always wins),
    else the shipped scenario of that name (".yaml" optional); else a one-line ConfigError
    with the nearest names."""
    if Path(arg).exists():
        return arg
    files = scenario_files()
    name = arg.removesuffix(".yaml")
    if name in files:
        return str(files[name])
    near = near_names(name, list(files))
    hint = f"; did you mean {', '.join(near)}?" if near else ""
    raise ConfigError(
        f"{arg}: no such file, nor a shipped scenario (rtht scenarios lists them){hint}"
    )
