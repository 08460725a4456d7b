"""One parameter model per job kind: the single source of defaults, limits and meanings.

The same pydantic models serve every door:

- the service validates a job's ``params`` with them (:func:`semidae.core.interfaces.tasks.validate_params`)
  and publishes their JSON Schemas (``GET /api/kinds``, and the OpenAPI components), from which
  the dashboard fills its forms' defaults and limits;
- the CLI takes its option defaults, choices and bounds from them (:func:`add_option`).

Units are in the field descriptions (the REST names are kept as they were: ``dt`` is seconds).
Unknown parameters are refused with their name, so a misspelt option never passes silently.
Ids of stored recordings and models are strings here; the service replaces them by file paths
and description dicts before the job runs (``semidae.app.jobs.params.translate``).
"""

from __future__ import annotations

import argparse
import math
from typing import Annotated, Any, Literal, Optional, Union

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from semidae.core.common.limits import MAX_STEPS  # noqa: F401  (re-exported)



def _at_least_one(v):
    if v == "" or v == []:
        raise ValueError("at least one recording is required")
    return v


#: one recording id (a path once the service has translated it) or several
RecordingRefs = Annotated[Union[str, list[str]], AfterValidator(_at_least_one)]
#: the model a job runs on: a stored model id, "paper" (the vehicle's description, the default),
#: "reentry" (the vehicle's model file), an inline vehicle description, or a model file's text
#: as {"model_file": {"format": "toml" | "json", "text": "..."}}; the service replaces a stored
#: id by its description or file object before the job runs, and
#: :func:`semidae.core.interfaces.model_ref.resolve_model` turns any of them into a model
ModelRef = Union[str, dict[str, Any]]
MODEL_HELP = ("stored model id, 'paper' (the vehicle, default), 'reentry' (its model file), an inline "
              "description, or {model_file: {format, text}}")
#: names of a model file's alternatives to switch on
Alternatives = Annotated[list[str], Field(max_length=50)]


def _angle(x: float) -> float:
    if not math.isfinite(x) or abs(x) > 90:
        raise ValueError(f"must be a finite angle in [-90, 90] deg, got {x!r}")
    return x


AngleDeg = Annotated[float, AfterValidator(_angle)]


class _Params(BaseModel):
    # strict: JSON types as they are ("yes" is no boolean, 1.0 no step count); finite numbers only
    model_config = ConfigDict(extra="forbid", validate_default=True, strict=True, allow_inf_nan=False,
                              defer_build=True)  # validators built on first use: a command uses one model


class SignalSpec(BaseModel):
    """A generated control sequence: ``kind`` and ``seed``; other generator options by name."""

    model_config = ConfigDict(extra="allow")

    kind: Literal["steps", "doublet", "polyharmonic"] = Field("steps", description="generator")
    seed: int = Field(1, ge=0, description="seed of the PCG64 generator")


class SimulateParams(_Params):
    """Simulate a model on one control sequence: ``alpha_deg`` values, a recording, or a signal."""

    model: Optional[ModelRef] = Field(None, description=MODEL_HELP)
    alternatives: Alternatives = Field([], description="a model file's named alternatives to switch on")
    alpha_deg: Optional[list[AngleDeg]] = Field(None, min_length=2, description="alpha per row, deg (row k held over [t_k, t_k+1))")
    recording: Optional[str] = Field(None, description="recording whose t and controls (alpha_deg for the vehicle, "
                                                      "a model file's control columns) drive the simulation")
    signal: Optional[SignalSpec] = Field(None, description="generated control sequence (default: random steps, seed 1)")
    steps: int = Field(400, ge=1, le=MAX_STEPS, description="number of steps of a generated signal")
    dt: float = Field(0.2, ge=1e-6, le=60.0, description="step of a generated signal, s")
    stages: int = Field(3, ge=1, le=7, description="Radau IIA stages s (order 2s-1)")
    reduction: Literal["baumgarte", "index2"] = Field(
        "baumgarte", description="algebraic form: the paper's 0 = 2g' + g (baumgarte) or 0 = g at every stage")

    @model_validator(mode="after")
    def _one_source(self):
        sources = [k for k in ("alpha_deg", "recording", "signal") if getattr(self, k) is not None]
        if len(sources) > 1:
            raise ValueError(f"give one control source, not {sources}")
        if not sources:
            self.signal = SignalSpec()
        return self


class TrainParams(_Params):
    """Train a neural module of the model through the dynamics on recordings."""

    model: Optional[ModelRef] = Field(None, description=MODEL_HELP)
    alternatives: Alternatives = Field([], description="a model file's named alternatives to switch on")
    recordings: RecordingRefs = Field(..., description="training recordings")
    validation: Optional[RecordingRefs] = Field(None, description="validation recordings (early stopping)")
    module: Union[str, list[str]] = Field(
        "lift_coefficient", description="the slot to train: the vehicle's lift_coefficient (the paper's C_L(alpha), "
                                        "default) or drag_coefficient; for a model file one or more of its neural "
                                        "slots (none unless given)")
    constants: list[str] = Field([], max_length=1000, description="a model file's constants to fit as well "
                                                                  "(kept inside their declared bounds)")
    module_kind: Literal["mlp", "correction", "rbf"] = Field(
        "mlp", description="mlp: an MLP pretrained on the law, replacing it (the paper's way); correction: the law "
                           "plus an MLP correction; rbf: the law plus an RBF-network correction")
    hidden: int = Field(5, ge=1, le=500, description="hidden neurons (MLP) or Gaussian units (RBF)")
    observe: list[str] = Field(["A_deg"], min_length=1, description="observed channels, weighted by their noise level")
    max_iterations: int = Field(30, ge=1, le=10_000, description="Levenberg-Marquardt iterations")
    seed: int = Field(0, ge=0, description="seed of the module initialisation")
    restarts: int = Field(0, ge=0, le=20, description="extra starts from fresh initialisations; the best on validation is kept")
    ridge: float = Field(0.0, ge=0.0, description="weight of the ridge / smoothness penalty")
    optimizer: Literal["lm", "minpack"] = Field(
        "lm", description="Levenberg-Marquardt variant: 'lm' (Nielsen damping) or 'minpack' (MINPACK's trust region); "
                          "both use the RTRL Jacobian")
    robust: Literal["none", "huber"] = Field(
        "none", description="spikes in the training recordings: none (plain least squares) or huber (IRLS with "
                            "Huber weights, the diagnosis' spike score; the rows treated as outliers are listed)")

    @field_validator("observe", mode="before")
    @classmethod
    def _one_channel(cls, v):
        return [v] if isinstance(v, str) else v


class ReproduceParams(_Params):
    """The paper's experiment end to end."""

    quick: bool = Field(False, description="small sizes for a first look (a few seconds of CPU; the full run takes about a minute)")
    seed: int = Field(0, ge=0, description="seed of the control sequences")


class DiagnoseParams(_Params):
    """Locate and explain a model-data mismatch."""

    model: Optional[ModelRef] = Field(None, description="nominal model: stored id, 'paper', or an inline description")
    recordings: RecordingRefs = Field(..., description="recordings to diagnose")
    holdout: Optional[RecordingRefs] = Field(None, description="holdout recordings the correction must predict")
    initial_state_sigma: Optional[dict[str, Any]] = Field(
        None, description="1 sigma of the prior on each re-estimated initial state by channel, boundary units "
                          "(\"inf\": no prior); checked against the model's states")
    noise_model: Literal["auto", "ar", "white"] = Field(
        "auto", description="sensor noise model per channel: auto (the default: AR(p) where the data support "
                            "it, p by BIC, else white), ar (AR(p >= 1) on every channel), white (independent "
                            "samples: the pipeline of recordings with white noise only)")
    robust: Literal["huber", "none"] = Field(
        "huber", description="spikes: huber (found and down-weighted, listed in the report) or none")
    test: Optional[RecordingRefs] = Field(
        None, description="model file only: test recordings, evaluated (free run from the first recording's fitted "
                          "initial state), never used to fit or choose")
    calibrate: list[str] = Field([], description="model file only: constants fitted as part of the nominal model")
    exclude: list[str] = Field([], description="hypotheses left out of the library: for a model file ids "
                                               "(constant:k1) or kinds (sensor_delay); for the vehicle library "
                                               "candidates by id or id:variant (lift_coefficient:ripple), so the "
                                               "diagnosis finds the effect by the general route, a neural module "
                                               "written as a formula")
    sigma: Literal["data", "file"] = Field(
        "data", description="model file only: sensor noise from the recordings' second differences (data) or the "
                            "outputs' declared sigma (file)")


class SynthParams(_Params):
    """Make a recording from a truth model with concealed effects."""

    model: Optional[ModelRef] = Field(None, description="nominal model: " + MODEL_HELP)
    alternatives: Alternatives = Field([], description="a model file's named alternatives to switch on")
    effects: list[str] = Field([], description="concealed effects, 'ID[=PARAMS][@onset_s=T]' each; for a model file "
                                               "an alternative's NAME or CONSTANT=VALUE (file units)")
    recording: Optional[str] = Field(None, description="a model file: the recording whose controls drive the truth "
                                                      "(default a random-steps signal over each control's range)")
    seed: int = Field(1, ge=0, description="seed of the control signal and the noise")
    noise: float = Field(1.0, ge=0.0, le=100.0, description="multiple of the default sensor noise")
    steps: int = Field(400, ge=1, le=MAX_STEPS, description="number of steps")
    channels: Optional[list[str]] = Field(None, min_length=1, description="channels to keep (default all)")
    drop_fraction: float = Field(0.0, ge=0.0, le=0.9, description="fraction of each channel's cells made missing "
                                                                  "(lost samples) at random rows")
    slow: list[str] = Field([], description="slow sensors, CHANNEL:K each: the channel kept only on every K-th row")


#: the parameter model of each job kind the core offers
PARAMS: dict[str, type[_Params]] = {
    "simulate": SimulateParams, "train": TrainParams, "reproduce": ReproduceParams,
    "diagnose": DiagnoseParams, "synth": SynthParams,
}


class ParamsError(ValueError):
    """Bad job parameters; ``field`` is a dotted path such as ``params.steps`` or ``params.alpha_deg[3]``."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def _is_type_tag(part) -> bool:
    """Pydantic puts union members and validators into an error's location (``str``, ``list[str]``)."""
    return isinstance(part, str) and (part in ("str", "int", "float", "bool", "dict", "list")
                                      or any(c in part for c in "[(-"))


def _field_path(loc: tuple) -> str:
    path = "params"
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else f".{part}"
    return path


def parse_params(kind: str, params: Any) -> _Params:
    """The validated parameter model of ``kind``; :class:`ParamsError` naming the first bad field."""
    if kind not in PARAMS:
        raise ParamsError("kind", f"unknown kind {kind!r}; kinds: {', '.join(PARAMS)}")
    if not isinstance(params, dict):
        raise ParamsError("params", "must be an object")
    try:
        return PARAMS[kind].model_validate(params)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = tuple(p for p in err["loc"] if not _is_type_tag(p))
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = f"unknown parameter; {kind} takes {', '.join(PARAMS[kind].model_fields)}"
        raise ParamsError(_field_path(loc), msg) from None


def schemas() -> dict[str, dict]:
    """JSON Schema of every kind's parameters (defaults, limits, descriptions)."""
    return {kind: model.model_json_schema() for kind, model in PARAMS.items()}


# ------------------------------------------------------------------------------- the CLI side
def field_specs(model: type[_Params]) -> dict[str, dict]:
    """Plain facts of every optional field of ``model`` for the CLI
    (:func:`semidae.core.interfaces.cli_options.field_specs` keeps them in the cache)."""
    out = {}
    for name, info in model.model_fields.items():
        if info.is_required() or info.default_factory is not None:
            continue
        ann = info.annotation
        choices = getattr(ann, "__args__", None) if getattr(ann, "__origin__", None) is Literal else None
        kind = ("bool" if ann is bool else "choices" if choices is not None else "int" if ann is int
                else "float" if ann is float else "value")
        low = next((m.ge for m in info.metadata if getattr(m, "ge", None) is not None), None)
        high = next((m.le for m in info.metadata if getattr(m, "le", None) is not None), None)
        out[name] = {"default": info.default, "description": info.description or "", "kind": kind,
                     "choices": list(choices) if choices is not None else None, "low": low, "high": high}
    return out


def add_option(parser: argparse.ArgumentParser, model: type[_Params], name: str, *flags: str,
               help: str | None = None, **kwargs) -> argparse.Action:
    """Add ``--name`` (or ``flags``) with the default, bounds, choices and meaning of ``model.name``
    (:func:`semidae.core.interfaces.cli_options.add_field_option`)."""
    from semidae.core.interfaces.cli_options import add_field_option

    return add_field_option(parser, field_specs(model)[name], name, *flags, help=help, **kwargs)
