"""The config loader under random input: a valid config or a one-line ConfigError, nothing
else (bench/fuzz_config.py runs the same strategies for thousands of cases)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).parent))
from config_cases import SEED_FILES, alias_bombs, check, dump, mutated_docs, yaml_text  # noqa: E402

from rtht.config import ConfigError, load_any  # noqa: E402

FUZZ = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@pytest.mark.parametrize("path", SEED_FILES, ids=lambda p: p.name)
def test_shipped_files_load(path):
    assert check(path)["valid"] >= 1


@pytest.mark.slow
@FUZZ
@given(text=yaml_text)
def test_random_yaml_text(tmp_path, text):
    path = tmp_path / "in.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    check(path)


@pytest.mark.slow
@FUZZ
@given(doc=mutated_docs())
def test_mutated_shipped_files(tmp_path, doc):
    path = tmp_path / "in.yaml"
    path.write_text(dump(doc), encoding="utf-8")
    check(path)


@settings(max_examples=50, deadline=None)
@given(data=st.binary(max_size=400))
def test_binary_junk(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("bin") / "in.yaml"
    path.write_bytes(data)
    check(path)


@settings(max_examples=30, deadline=None)
@given(text=alias_bombs())
def test_alias_bombs_are_refused_or_small(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("bomb") / "in.yaml"
    path.write_text(text)
    check(path)


def test_billion_laughs_is_refused_at_parse(tmp_path):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines))
    with pytest.raises(ConfigError, match="aliases expand past"):
        load_any(path)


@pytest.mark.slow
@pytest.mark.parametrize("text", ["a: " + "[" * 100_000, "a:\n" + "  - " * 20_000 + "1"])
def test_very_deep_nesting_is_one_line(tmp_path, text):
    path = tmp_path / "deep.yaml"
    path.write_text(text)
    check(path)


def test_modest_aliases_still_load(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text(
        "backend: sim\nsim:\n  interface_actuator: &act {bandwidth: 30.0}\n"
        "  excitation_actuator: *act\n"
    )
    kind, rig = load_any(path)
    assert kind == "rig" and rig.sim.excitation_actuator.bandwidth == 30.0
