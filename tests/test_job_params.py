"""One parameter model per job kind: the service, the CLI and the published schema agree."""

from __future__ import annotations

import argparse

import pytest

from semidae.core.interfaces import job_params as jp
from semidae.core.interfaces.cli import build_parser, _load_extra_commands
from semidae.core.interfaces.tasks import TaskInputError, validate_params


def _cli_defaults(command: str, *required: str) -> argparse.Namespace:
    _load_extra_commands()
    return build_parser().parse_args([command, *required])


@pytest.mark.parametrize("command,model,required,fields", [
    ("train", jp.TrainParams, ["r.csv", "--out", "d"],
     ["module", "module_kind", "hidden", "observe", "max_iterations", "ridge", "seed", "restarts", "optimizer",
      "robust"]),
    ("synth", jp.SynthParams, ["--out", "r.csv"], ["seed", "noise", "steps", "drop_fraction", "slow"]),
    ("reproduce", jp.ReproduceParams, ["--out", "d"], ["quick", "seed"]),
])
def test_cli_defaults_are_the_models(command, model, required, fields):
    args = _cli_defaults(command, *required)
    for name in fields:
        assert getattr(args, name) == model.model_fields[name].default, name


@pytest.mark.parametrize("command,argv,text", [
    ("train", ["--hidden", "501"], "--hidden must be in 1..500"),
    ("train", ["--ridge", "-1"], "--ridge must be in 0.0..inf"),
    ("synth", ["--noise", "nan"], "--noise must be finite"),
    ("synth", ["--steps", "1000001"], "--steps must be in 1..1000000"),
    ("synth", ["--drop-fraction", "0.95"], "--drop-fraction must be in 0.0..0.9"),
])
def test_cli_bounds_are_the_models(command, argv, text, capsys):
    _load_extra_commands()
    base = {"train": ["r.csv", "--out", "d"], "synth": ["--out", "r.csv"]}[command]
    with pytest.raises(SystemExit):
        build_parser().parse_args([command, *base, *argv])
    assert text in capsys.readouterr().err


def test_service_defaults_are_the_models():
    p = validate_params("synth", {})
    assert p["seed"] == jp.SynthParams.model_fields["seed"].default == 1  # the CLI's synth seed, too
    p = validate_params("train", {"recordings": "x.csv"})
    assert {k: p[k] for k in ("hidden", "observe", "optimizer")} == {"hidden": 5, "observe": ["A_deg"], "optimizer": "lm"}
    p = validate_params("simulate", {})
    assert p["signal"] == {"kind": "steps", "seed": 1} and p["steps"] == 400


@pytest.mark.parametrize("kind,params,field,text", [
    ("train", {"recordings": "x.csv", "hiden": 3}, "params.hiden", "unknown parameter"),
    ("train", {"recordings": "x.csv", "hidden": 501}, "params.hidden", "less than or equal to 500"),
    ("simulate", {"steps": 2.0}, "params.steps", "valid integer"),
    ("simulate", {"alpha_deg": [40, 95]}, "params.alpha_deg[1]", "[-90, 90]"),
    ("synth", {"steps": 1_000_001}, "params.steps", "1000000"),
    ("reproduce", {"quick": 1}, "params.quick", "boolean"),
])
def test_service_refusals_name_the_field(kind, params, field, text):
    with pytest.raises(TaskInputError) as info:
        validate_params(kind, params)
    assert info.value.field == field and text in info.value.message


def test_the_published_schema_carries_defaults_and_limits():
    s = jp.schemas()["train"]["properties"]
    assert s["hidden"]["default"] == 5 and s["hidden"]["maximum"] == 500 and s["hidden"]["minimum"] == 1
    assert set(jp.schemas()) == {"simulate", "train", "reproduce", "diagnose", "synth"}


def test_api_kinds_and_openapi_publish_the_models(tmp_path):
    from fastapi.testclient import TestClient

    from semidae.app.config import Settings
    from semidae.app.main import create_app

    with TestClient(create_app(Settings(data_dir=tmp_path / "data")), base_url="http://localhost") as c:
        kinds = {k["name"]: k["parameters"] for k in c.get("/api/kinds").json()}
        assert kinds["train"] == jp.schemas()["train"]
        components = c.get("/openapi.json").json()["components"]["schemas"]
        assert components["TrainParams"]["properties"]["hidden"]["maximum"] == 500
        assert components["SimulateParams"]["properties"]["signal"]["anyOf"][0]["$ref"] == "#/components/schemas/SignalSpec"
