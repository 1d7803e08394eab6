"""params.yaml validation: the shipped file passes, bad input names the field."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from koopcli.errors import ParamsError
from koopcli.params import load_params, parse_params

from .conftest import tiny_params_dict

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_params_validate() -> None:
    params = load_params(ROOT / "params.yaml")
    for system in params.systems:
        assert params.simulation(system).n_train > 0
        assert params.clustering(system).n_centers > 0
        for model in params.models:
            assert params.model_config_for(system, model) is not None


def test_shipped_params_cover_every_key_dvc_declares() -> None:
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    for system in raw["systems"]:
        assert system in raw["simulate"] and system in raw["cluster_rbf"]
        assert "stride" in raw["train"][system]
        for model in raw["models"]:
            assert model in raw["train"][system], f"train.{system}.{model} missing"


def bad(mutate) -> str:
    raw = tiny_params_dict()
    mutate(raw)
    with pytest.raises(ParamsError) as info:
        parse_params(raw)
    return str(info.value)


def test_negative_mass_names_the_field_and_value() -> None:
    msg = bad(lambda r: r["simulate"]["block"].update(mass=-1))
    assert msg == "params.yaml: simulate.block.mass: Input should be greater than 0 (got -1)"


def test_typo_is_refused() -> None:
    msg = bad(lambda r: r["cluster_rbf"]["block"].update(n_centres=10))
    assert "cluster_rbf.block.n_centres: Extra inputs are not permitted" in msg


def test_every_bad_field_gets_its_own_line() -> None:
    def two(r):
        r["simulate"]["block"]["mass"] = 0
        r["evaluate"]["confidence"] = 2

    lines = bad(two).splitlines()
    assert len(lines) == 2
    assert any("simulate.block.mass" in line for line in lines)
    assert any("evaluate.confidence" in line for line in lines)


def test_unknown_system_and_missing_section() -> None:
    assert "unknown system 'cube'" in bad(lambda r: r.update(systems=["cube"]))
    assert "unknown model 'gp'" in bad(lambda r: r.update(models=["gp"]))
    assert "simulate.block: missing" in bad(lambda r: r["simulate"].pop("block"))


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ParamsError, match="params file not found"):
        load_params(tmp_path / "nope.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("seed: [1,\n")
    with pytest.raises(ParamsError, match="not valid YAML"):
        load_params(broken)
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("3\n")
    with pytest.raises(ParamsError, match="expected a mapping"):
        load_params(scalar)
