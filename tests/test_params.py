"""params.yaml validation: the shipped files pass, bad input names the field."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from koopcli.errors import ParamsError
from koopcli.models import MODELS
from koopcli.params import Params, fingerprint, load_params, parse_params
from koopcli.systems import SYSTEMS

from .conftest import tiny_params_dict

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [ROOT / "params.yaml", ROOT / "ci" / "smoke-params.yaml"]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_params_validate(path: Path) -> None:
    params = load_params(path)
    assert params.systems and params.all_models
    for entry, module in params.systems.items():
        assert module in SYSTEMS and params.module(entry) == module
        assert isinstance(params.simulation(entry), SYSTEMS[module].Config)
        assert params.simulation(entry).n_train > 0
        assert params.stride(entry) >= 1
        for model in params.top.rbf_models:
            assert params.rbf_set(entry, model).n_centers > 0
        for model in params.models_of(entry):
            config = params.model_config_for(entry, model)
            assert isinstance(config, MODELS[model].estimator.Config)


STUDIES = [*SHIPPED, *sorted((ROOT / "studies").glob("*.yaml"))]


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.name)
def test_shipped_params_name_every_rbf_set_and_no_empty_model_block(path: Path) -> None:
    """Every entry states its stride and RBF sets; no model block is an empty ``{}`` (an
    absent block takes the code defaults: issue 33)."""
    raw = yaml.safe_load(path.read_text())
    assert isinstance(raw["systems"], dict)
    for entry in raw["systems"]:
        assert entry in raw["simulate"]
        assert "stride" in raw["train"][entry]
        empty = [m for m, block in raw["train"][entry].items() if block in ({}, None)]
        assert not empty, f"train.{entry}: drop the empty blocks {empty}"
        for model in raw["rbf_models"]:
            assert model in raw["cluster_rbf"][entry], f"cluster_rbf.{entry}.{model} missing"


def test_shipped_model_blocks_do_not_repeat_the_code_defaults() -> None:
    """One source of defaults: a train.<entry>.<model> key in params.yaml is a choice of
    the study (it differs from the Config's default); the rest comes from the code and
    `koop params` shows it. (simulate.<entry> is the physical record and lists every key;
    an RBF set's n_centers, eps and placement have no default.)"""
    raw = yaml.safe_load(SHIPPED[0].read_text())
    repeats = []
    for entry, section in raw["train"].items():
        for model, block in section.items():
            if model == "stride":
                continue
            default = MODELS[model].estimator.Config()
            repeats += [f"train.{entry}.{model}.{key}" for key, value in (block or {}).items()
                        if getattr(default, key) == getattr(
                            type(default).model_validate({key: value}), key)]
    assert not repeats, f"these repeat the code default; drop them: {repeats}"


def _leaves(tree: dict, prefix: tuple = ()) -> list[tuple[tuple, Any]]:
    out = []
    for key, value in tree.items():
        if isinstance(value, dict) and value:
            out += _leaves(value, (*prefix, key))
        elif not isinstance(value, dict):
            out.append(((*prefix, key), value))
    return out


def _has(tree: Any, path: tuple) -> bool:
    for key in path:
        if not isinstance(tree, dict) or key not in tree:
            return False
        tree = tree[key]
    return True


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_dvc_exp_run_set_reaches_every_key(path: Path, tmp_path: Path) -> None:
    """`dvc exp run -S` applies its overrides with DVC's own hydra code: every key a stage
    reads takes one, as `key=value` where params.yaml lists it, `+key=value` where the
    code default fills it in, and the override lands in the validated params."""
    from dvc.utils.hydra import apply_overrides

    copy_path = tmp_path / "params.yaml"
    copy_path.write_text(path.read_text())
    raw = yaml.safe_load(path.read_text())
    leaves = [(k, v) for k, v in _leaves(load_params(path).resolved())
              if k[0] in ("simulate", "cluster_rbf", "train", "evaluate", "report")]
    assert len(leaves) > 50
    overrides = []
    for key, value in leaves:
        text = "null" if value is None else yaml.safe_dump(value, default_flow_style=True)
        text = text.strip().removesuffix("...").strip()
        overrides.append(f"{'' if _has(raw, key) else '+'}{'.'.join(key)}={text}")
    apply_overrides(copy_path, overrides)
    after = yaml.safe_load(copy_path.read_text())
    for key, _ in leaves:
        assert _has(after, key), ".".join(key)
    assert load_params(copy_path).resolved() == load_params(path).resolved()
    # and a changed value arrives where the stage reads it
    copy_path.write_text(path.read_text())
    entry = next(iter(raw["systems"]))
    apply_overrides(copy_path, [f"+train.{entry}.dkn.lr=0.0003", "evaluate.n_boot=321"])
    changed = load_params(copy_path)
    assert changed.model_config_for(entry, "dkn").lr == 0.0003
    assert changed.evaluate.n_boot == 321


# --- one definition per physics: variants merge their base (issue 20) --------------------

VARIANTS = {
    # variant -> (its base, every key it states itself, with the value it sets)
    "block_u": ("block", {
        "excitation": {"u_max": [9.81], "hold_range": [0.05, 0.5], "p_zero": 0.2},
        "n_train": 200,
    }),
    "peg_u": ("peg", {
        "excitation": {"u_max": [0.3, 0.5], "hold_range": [0.01, 0.05], "step_multiple": 5},
        "n_train": 400, "n_val": 80,
    }),
}

PEG_U = {
    # the resolved simulate.peg_u as it was written out in full before the merge keys
    "n_train": 400, "n_val": 80, "duration": 0.2, "dt": 0.0001, "rtol": 1e-08,
    "atol": 1e-10, "velocity_atol": 1e-08, "integrator": "fast",
    "excitation": {"u_max": [0.3, 0.5], "hold_range": [0.01, 0.05], "p_zero": 0.2,
                   "step_multiple": 5},
    "peg_width": 0.02, "peg_length": 0.06, "peg_mass": 0.1, "clearance": 0.001,
    "chamfer_width": 0.005, "chamfer_angle_deg": 50.0, "radius_c": 0.001, "radius_a": 0.001,
    "hole_depth": 0.04, "stiffness": 1000000.0, "damping": 200.0,
    "contact_model": "kelvin_voigt", "hunt_crossley_damping": 1.5,
    "friction_coefficient": 0.4, "friction_velocity": 0.001, "gravity": 9.81,
    "drop_height": [0.002, 0.02], "landing_fraction": [0.1, 0.9], "tilt_max_deg": 3.0,
    "xdot_range": [0.0, 0.0], "ydot_range": [0.0, 0.0], "thetadot_range": [0.0, 0.0],
    "settle_after_two_point": 0.005, "domain_tilt_max_deg": 20.0, "wedge_slide_max": 0.0005,
}


def _own_keys(text: str, section: str, entry: str) -> list[str]:
    """The keys ``section.entry`` writes itself in YAML ``text`` (not those it merges)."""
    node = yaml.compose(text)
    for name in (section, entry):
        node = next(v for k, v in node.value if k.value == name)
    return [k.value for k, _ in node.value if k.value != "<<"]


def test_shipped_variants_state_only_what_differs_from_their_base() -> None:
    text = SHIPPED[0].read_text()
    raw = yaml.safe_load(text)["simulate"]
    for variant, (base, differs) in VARIANTS.items():
        assert sorted(_own_keys(text, "simulate", variant)) == sorted(differs), variant
        assert raw[variant] == {**raw[base], **differs}, variant


def test_shipped_peg_u_resolves_to_the_values_it_had_written_out() -> None:
    resolved = load_params(SHIPPED[0]).resolved()["simulate"]
    assert {k: resolved["peg_u"][k] for k in PEG_U} == PEG_U
    peg = resolved["peg"]
    assert {k: v for k, v in resolved["peg_u"].items() if k not in VARIANTS["peg_u"][1]} == {
        k: v for k, v in peg.items() if k not in VARIANTS["peg_u"][1]}


def test_dvc_set_on_a_variant_leaves_its_base_and_the_other_variants(tmp_path: Path) -> None:
    """DVC's -S rewrites the file with ruamel: it keeps the merge keys but writes each
    variant's inherited keys out (same values); only the key that was set changes."""
    from dvc.utils.hydra import apply_overrides

    copy_path = tmp_path / "params.yaml"
    copy_path.write_text(SHIPPED[0].read_text())
    apply_overrides(copy_path, ["simulate.peg_u.stiffness=2e6"])
    assert "<<: *peg" in copy_path.read_text()
    before = load_params(SHIPPED[0]).resolved()["simulate"]
    after = load_params(copy_path).resolved()["simulate"]
    assert after["peg_u"] == {**before["peg_u"], "stiffness": 2e6}
    assert {e: v for e, v in after.items() if e != "peg_u"} == {
        e: v for e, v in before.items() if e != "peg_u"}


def test_the_peg_wide_study_keeps_the_peg_physics() -> None:
    """peg_wide moved to studies/peg_wide.yaml (the 30-minute budget): its physics is the
    peg's, and it differs only in the task window, the drop length and its size."""
    wide = load_params(SHIPPED[0].parent / "studies" / "peg_wide.yaml")
    resolved = wide.resolved()["simulate"]["peg_wide"]
    peg = load_params(SHIPPED[0]).resolved()["simulate"]["peg"]
    differs = {"settle_after_two_point": None, "domain_tilt_max_deg": None,
               "n_train": 300, "n_val": 60, "duration": 0.4}
    assert {k: resolved[k] for k in differs} == differs
    assert {k: v for k, v in resolved.items() if k not in differs} == {
        k: v for k, v in peg.items() if k not in differs}


def test_tiny_params_validate() -> None:
    params = parse_params(tiny_params_dict())
    assert isinstance(params, Params)
    assert params.all_models == ("freeze", "dmd", "knn", "poly", "rbf", "rbf_uniform")
    assert params.rbf_set("block", "rbf_uniform").placement == "uniform"
    assert params.model_config_for("block", "knn").k == 2
    assert params.evaluate.horizons == (10, 50)


def bad(mutate) -> str:
    raw = tiny_params_dict()
    mutate(raw)
    with pytest.raises(ParamsError) as info:
        parse_params(raw)
    return str(info.value)


def test_negative_mass_names_the_field_and_value() -> None:
    msg = bad(lambda r: r["simulate"]["block"].update(mass=-1))
    assert msg == "params.yaml: simulate.block.mass: Input should be greater than 0 (got -1)"


def test_typos_are_refused_in_every_block() -> None:
    msg = bad(lambda r: r["cluster_rbf"]["block"]["rbf"].update(n_centres=10))
    assert "cluster_rbf.block.rbf.n_centres: unknown key (got 10); did you mean 'n_centers'?" in msg
    msg = bad(lambda r: r["train"]["block"]["knn"].update(kk=3))
    assert msg == ("params.yaml: train.block.knn.kk: unknown key (got 3); did you mean 'k'? "
                   "(`koop params train.block.knn` lists the keys)")
    msg = bad(lambda r: r["simulate"]["block"].update(masss=1.0))
    assert "simulate.block.masss: unknown key (got 1.0); did you mean 'mass'?" in msg
    msg = bad(lambda r: r["evaluate"].update(horizon=[3]))
    assert "evaluate.horizon: unknown key; did you mean 'horizons'?" in msg
    msg = bad(lambda r: r.update(sead=1))
    assert msg == ("params.yaml: sead: unknown key (got 1); did you mean 'seed'? (`koop params` "
                   "lists the keys)")


def test_a_typo_names_the_closest_key_at_any_depth() -> None:
    """Issue 32: `n_trian` got pydantic's wording and no suggestion."""
    msg = bad(lambda r: r["simulate"]["block"].update(n_trian=10))
    assert "simulate.block.n_trian: unknown key (got 10); did you mean 'n_train'?" in msg
    msg = bad(lambda r: r["evaluate"].update(measured={"horizon": [5]}))
    assert "evaluate.measured.horizon: unknown key; did you mean 'horizons'?" in msg
    msg = bad(lambda r: r["simulate"]["block"].update(excitation={"u_max": [1.0], "p_zeor": 0}))
    assert "simulate.block.excitation.p_zeor: unknown key (got 0); did you mean 'p_zero'?" in msg

    def control_typo(r):
        r["control"] = {"block": {"entry": "block", "modles": ["rbf"]}}
    assert "control.block.modles: unknown key; did you mean 'models'?" in bad(control_typo)
    # nothing close: no guess, the listing command instead
    msg = bad(lambda r: r["train"]["block"]["knn"].update(zzzzzz=1))
    assert msg.endswith("train.block.knn.zzzzzz: unknown key (got 1); `koop params "
                        "train.block.knn` lists the keys")


def test_unknown_names_suggest_the_closest_valid_one() -> None:
    assert "unknown model 'rbff'; choose from" in bad(lambda r: r["models"].append("rbff"))
    assert "did you mean 'rbf'?" in bad(lambda r: r["models"].append("rbff"))
    assert "did you mean 'block'?" in bad(lambda r: r.update(systems={"block": "blok"}))
    assert "train.block.knnn: not a model" in bad(
        lambda r: r["train"]["block"].update(knnn={}))
    assert "did you mean 'knn'?" in bad(lambda r: r["train"]["block"].update(knnn={}))
    assert "did you mean 'block'?" in bad(lambda r: r["simulate"].update(blok={}))
    assert "did you mean 'rbf'?" in bad(lambda r: r.update(multistep=["rbff"]))


def test_every_bad_field_gets_its_own_line() -> None:
    def two(r):
        r["simulate"]["block"]["mass"] = 0
        r["train"]["block"]["poly"]["degree"] = 1

    lines = bad(two).splitlines()
    assert len(lines) == 2
    assert any("simulate.block.mass" in line for line in lines)
    assert any("train.block.poly.degree" in line for line in lines)
    lines = bad(lambda r: r["evaluate"].update(confidence=2, n_boot=1)).splitlines()
    assert len(lines) == 2


def test_systems_must_map_entries_to_known_modules() -> None:
    assert "systems: Input should be a valid dictionary" in bad(
        lambda r: r.update(systems=["block"])
    )
    msg = bad(lambda r: r.update(systems={"block": "cube"}))
    assert "systems.block: unknown system 'cube'" in msg and "'block', 'mujoco', 'peg'" in msg


def test_a_model_in_the_wrong_list_names_the_right_one() -> None:
    def rbf_in_models(r):
        r["models"].append("rbf")
        r["rbf_models"].remove("rbf")

    msg = bad(rbf_in_models)
    assert "models: 'rbf' lifts with an RBF set; list it under rbf_models" in msg

    def dmd_in_rbf_models(r):
        r["rbf_models"].append("dmd")
        r["models"].remove("dmd")

    msg = bad(dmd_in_rbf_models)
    assert "rbf_models: 'dmd' does not lift with an RBF set; list it under models" in msg
    assert "unknown model 'gp'" in bad(lambda r: r["models"].append("gp"))
    assert "'dmd' is listed twice" in bad(lambda r: r["models"].append("dmd"))


def test_an_absent_model_block_takes_the_code_defaults() -> None:
    """Issue 33: every model needed a `{}` block; absent now means its Config's defaults,
    as an empty block or null does."""
    raw = tiny_params_dict()
    del raw["train"]["block"]["poly"], raw["train"]["block"]["freeze"]
    raw["train"]["block"]["dmd"] = None
    params = parse_params(raw)
    for model in ("poly", "freeze", "dmd"):
        config = params.model_config_for("block", model)
        assert config == MODELS[model].estimator.Config(), model
    assert params.resolved()["train"]["block"]["poly"]["degree"] == 3


def test_missing_blocks_are_named() -> None:
    msg = bad(lambda r: r["cluster_rbf"]["block"].pop("rbf_uniform"))
    assert "cluster_rbf.block.rbf_uniform: missing (model 'rbf_uniform' is in rbf_models)" in msg
    assert "simulate.block: missing" in bad(lambda r: r["simulate"].pop("block"))
    assert "train.block: missing" in bad(lambda r: r["train"].pop("block"))


def test_blocks_for_things_outside_the_study_are_refused() -> None:
    msg = bad(lambda r: r["train"]["block"].update(dkn={}))
    assert "train.block.dkn: not a model of the study" in msg
    msg = bad(lambda r: r["cluster_rbf"]["block"].update(combined={}))
    assert "cluster_rbf.block.combined: 'combined' is not in rbf_models" in msg
    msg = bad(lambda r: r["simulate"].update(peg={}))
    assert "simulate.peg: 'peg' is not in systems" in msg


@pytest.mark.parametrize("stride", [0, -1, True, "2", 1.5])
def test_stride_must_be_a_positive_integer(stride: Any) -> None:
    msg = bad(lambda r: r["train"]["block"].update(stride=stride))
    assert "train.block.stride: must be an integer >= 1" in msg


def test_variants_of_one_module_are_separate_entries() -> None:
    raw = tiny_params_dict()
    raw["systems"]["slow"] = "block"
    raw["simulate"]["slow"] = {**raw["simulate"]["block"], "mass": 5.0}
    raw["cluster_rbf"]["slow"] = copy.deepcopy(raw["cluster_rbf"]["block"])
    raw["train"]["slow"] = {**copy.deepcopy(raw["train"]["block"]), "stride": 2}
    params = parse_params(raw)
    assert params.module("slow") == "block"
    assert params.simulation("slow").mass == 5.0 and params.simulation("block").mass == 1.0
    assert (params.stride("block"), params.stride("slow")) == (1, 2)


def test_accessors_name_the_entries_and_models() -> None:
    params = parse_params(tiny_params_dict())
    with pytest.raises(ParamsError, match=r"'peg' is not a study entry; choose one of \['block'\]"):
        params.simulation("peg")
    with pytest.raises(ParamsError, match="train.block.dkn: missing"):
        params.model_config_for("block", "dkn")
    with pytest.raises(ParamsError, match="cluster_rbf.block.dmd: missing"):
        params.rbf_set("block", "dmd")
    assert params.dump()["systems"] == {"block": "block"}
    assert fingerprint(params.dump()) == fingerprint(parse_params(tiny_params_dict()).dump())


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ParamsError, match="params file not found"):
        load_params(tmp_path / "nope.yaml")
    with pytest.raises(ParamsError, match="is a directory"):
        load_params(tmp_path)
    broken = tmp_path / "broken.yaml"
    broken.write_text("seed: [1,\n")
    with pytest.raises(ParamsError, match="not valid YAML"):
        load_params(broken)
    assert "\n" not in str(pytest.raises(ParamsError, load_params, broken).value)
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("3\n")
    with pytest.raises(ParamsError, match="expected a mapping"):
        load_params(scalar)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00seed")
    with pytest.raises(ParamsError, match="cannot be read"):
        load_params(binary)


@pytest.mark.parametrize("model", ["dmd", "poly", "rbf"])
def test_round_off_ridge_is_a_params_error(model: str) -> None:
    bad(lambda r: r["train"]["block"][model].update(ridge=1e-15))


# --- property: parse_params raises ParamsError or returns Params, nothing else ------------

scalars = (
    st.none()
    | st.booleans()
    | st.integers(-3, 10**6)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8)
    | st.sampled_from(["block", "peg", "rbf", "dmd", "kmeans", "contact", "nearest", "auto", "cpu"])
)
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(
            st.text(max_size=8) | st.sampled_from(["block", "rbf", "stride"]), inner, max_size=4
        )
    ),
    max_leaves=12,
)


def _paths(tree: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(tree, dict):
        for key, value in tree.items():
            out += _paths(value, (*prefix, key))
    return out


def _set(tree: dict, path: tuple, value: Any) -> None:
    for key in path[:-1]:
        tree = tree[key]
    tree[path[-1]] = value


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_any_edit_of_valid_params_gives_params_or_a_params_error(data) -> None:
    raw = tiny_params_dict()
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p in _paths(raw) if p]
        path = data.draw(st.sampled_from(paths))
        action = data.draw(st.sampled_from(["set", "drop", "add"]))
        if action == "drop":
            parent = raw
            for key in path[:-1]:
                parent = parent[key]
            parent.pop(path[-1], None)
        elif action == "add" and isinstance(_get(raw, path), dict):
            _get(raw, path)[data.draw(st.text(max_size=6))] = data.draw(values)
        else:
            _set(raw, path, data.draw(values))
    _check_parse(raw)


@settings(max_examples=200, deadline=None)
@given(values)
def test_any_document_gives_params_or_a_params_error(doc) -> None:
    _check_parse(doc)
    if isinstance(doc, dict):
        _check_parse({**tiny_params_dict(), **doc})


def _get(tree: dict, path: tuple) -> Any:
    for key in path:
        tree = tree[key]
    return tree


def _check_parse(raw: Any) -> None:
    try:
        result = parse_params(raw)
    except ParamsError as exc:
        assert str(exc).startswith("params.yaml: "), "a ParamsError that names no source"
    else:
        assert isinstance(result, Params)
