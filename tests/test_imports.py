"""What importing rtht's config costs, and the one error root (issue 23, item 4).

Asserted on the modules a fresh interpreter has after the import (behaviour), never on time;
the timing is bench/cli_import.py's. That ``rtht --help``, ``status`` and the other client
commands import no scipy, hal or sims is tests/test_cli.py::
test_the_client_path_imports_nothing_heavy (against a real socket).
"""

from __future__ import annotations

import ast
import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from daemon_util import LIMIT_S

from rtht.errors import RthtError

REPO = Path(__file__).resolve().parents[1]
BACKENDS = ("scipy", "sims", "hal.sim", "hal.can", "can")  # a backend and what it pulls in


def fresh_modules(code: str) -> list[str]:
    """sys.modules of a fresh interpreter after ``code``."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    proc = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=LIMIT_S, cwd=REPO
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


def backend_modules(modules: list[str]) -> list[str]:
    return [m for m in modules if any(m == b or m.startswith(b + ".") for b in BACKENDS)]


@pytest.mark.parametrize("module", ["rtht.config", "rtht.excitation", "rtht.excitation.models"])
def test_the_config_and_the_excitation_import_no_backend(module):
    """The config names a backend and validates its section through the registry: importing
    it (or the excitation, which the config's test file holds) loads no backend and no scipy
    (rtht.config imported hal.sim, and with it scipy, before issue 23)."""
    modules = fresh_modules(f"import {module}")
    assert module in modules and backend_modules(modules) == [], backend_modules(modules)


def test_the_excitation_does_not_import_the_config():
    """The config <-> excitation cycle is gone: the models live in rtht.excitation.models."""
    modules = fresh_modules("import rtht.excitation")
    assert "rtht.excitation.models" in modules and "rtht.config" not in modules


def test_a_rig_naming_the_sim_loads_the_sim_backend_when_validated():
    """The other side of the same rule: the backend is loaded by name when a rig needs it."""
    modules = fresh_modules(
        "from rtht.config import RigConfig, validate\nvalidate(RigConfig, {}, 'rig')"
    )
    assert "hal.sim" in modules


def public_error_classes() -> list[tuple[str, str]]:
    """(module, class) of every public ``class ...Error`` in rtht/ and hal/, read from source
    so that a new one is found without being listed here."""
    found = []
    for path in sorted([*REPO.glob("rtht/**/*.py"), *REPO.glob("hal/**/*.py")]):
        tree = ast.parse(path.read_text(), str(path))
        module = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        for node in tree.body:
            is_class = isinstance(node, ast.ClassDef)
            if is_class and node.name.endswith("Error") and not node.name.startswith("_"):
                found.append((module, node.name))
    return found


def test_every_public_error_is_an_rtht_error():
    """One root: the CLI's single ``except RthtError`` prints every one of them as one line."""
    found = public_error_classes()
    names = {name for _, name in found}
    assert {"ConfigError", "HalError", "HostError", "DaemonError", "ClientError"} <= names
    outside = []
    for module, name in found:
        try:
            cls = getattr(importlib.import_module(module), name)
        except ModuleNotFoundError as exc:  # an optional stack this machine lacks (python-can)
            if (exc.name or "").split(".")[0] in ("rtht", "hal", "sims"):
                raise
            pytest.skip(f"{module}: {exc}")
        if not issubclass(cls, RthtError):
            outside.append(f"{module}.{name}")
    assert outside == []


def test_errors_keep_the_bases_code_catches_them_by():
    from rtht.config import ConfigError
    from rtht.log.reader import SchemaError
    from rtht.replay.loader import ReplayError
    from rtht.sweep.spec import SweepError

    assert issubclass(ReplayError, ValueError) and issubclass(SchemaError, ValueError)
    assert issubclass(SweepError, ConfigError)


def test_the_cli_prints_any_rtht_error_as_one_line(tmp_path, capsys):
    """A ConfigError (an unknown backend, the registry's HalError in its words) and a
    ClientError (no daemon) come out of the one handler as one line, exit 2, no traceback."""
    from rtht.cli import main

    rig = tmp_path / "rig.yaml"
    rig.write_text("backend: no-such-backend\n")
    assert main(["check", str(rig)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtht: error:") and err.count("\n") == 1 and "no-such-backend" in err
    assert main(["status", "--socket", str(tmp_path / "none.sock")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtht: error: no daemon at") and err.count("\n") == 1


def test_hal_imports_nothing_of_rtht_but_the_error_root():
    """hal is the backends' contract: it may derive HalError from rtht.errors (which imports
    nothing), and import nothing else of rtht, so a backend never pulls in the controller."""
    found = set()
    for path in sorted(REPO.glob("hal/**/*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                found.add(node.module)
            elif isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
    assert {m for m in found if m.split(".")[0] == "rtht"} == {"rtht.errors"}
    tree = ast.parse((REPO / "rtht" / "errors.py").read_text())
    imports = [n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom)]
    assert [getattr(n, "module", None) for n in imports] == ["__future__"]
