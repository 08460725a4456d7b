"""The model description file: a versioned JSON document, validated with pydantic.

It holds everything needed to rebuild a model bit for bit: physics options, constants (names
carry units), the initial state, the modules in every slot (laws with their parameters, neural
modules with their weights), correction slots, integrator settings and observation offsets.
The default is the paper's scenario (docs/vehicle.md). Unknown fields are rejected with their name.

    desc = default_description()
    model, setup = build_model(desc)          # DAEModel, Setup(t0_s, y0, dt_s, stages, form)
    desc2 = describe_model(model, setup, name="trained")   # after training: weights included
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from semidae.core.numerics.dae import DEG
from semidae.core.modules.laws import LAWS, module_from_dict
from semidae.core.models.reentry import (CONSTANTS, DT_S, INITIAL_STATE, PAPER_BETA0_DEG, REDUCTION, STAGES, STATES,
                                         T0_S, ReentryPhysics, default_modules, reentry_model)
from semidae.core.kernels.dae_model import DAEModel
from semidae.core.models.setup import Setup  # noqa: F401  (re-exported)
from semidae.core.models.description_data import CONSTANT_FIELDS, trained_document, write_document  # noqa: F401

SCHEMA_VERSION = 1

_DEFAULTS = {c[0]: c[1] for c in CONSTANTS}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", defer_build=True)  # validators built on first use


class Physics(_Strict):
    earth_rotation: bool = True
    gravity: Literal["spherical", "j2"] = "spherical"
    baumgarte: float = Field(2.0, gt=0, description="k in the reduction 0 = k g' + g")
    actuator_lag: bool = Field(False, description="α flown lags the commanded α (first order)")


class Constants(_Strict):
    reference_area_m2: float = Field(_DEFAULTS["reference_area"], gt=0)
    mass_kg: float = Field(_DEFAULTS["mass"], gt=0)
    earth_radius_m: float = Field(_DEFAULTS["earth_radius"], gt=0)
    earth_rotation_rate_radps: float = Field(_DEFAULTS["earth_rotation_rate"], ge=0, lt=1e-2)
    gravitational_parameter_m3ps2: float = Field(_DEFAULTS["gravitational_parameter"], gt=0)
    J2: float = Field(_DEFAULTS["J2"], ge=-0.1, le=0.1)
    actuator_time_constant_s: float = Field(_DEFAULTS["actuator_time_constant"], gt=0, le=100)


class InitialState(_Strict):
    t0_s: float = T0_S
    H_m: float = Field(INITIAL_STATE["H_m"], ge=0, le=1e6)
    xi_deg: float = Field(INITIAL_STATE["xi_deg"], ge=-360, le=720)
    lambda_deg: float = Field(INITIAL_STATE["lambda_deg"], gt=-90, lt=90)
    V_mps: float = Field(INITIAL_STATE["V_mps"], gt=0, le=2e4)
    gamma_deg: float = Field(INITIAL_STATE["gamma_deg"], gt=-90, lt=90)
    A_deg: float = Field(INITIAL_STATE["A_deg"], ge=-360, le=720)
    beta_guess_deg: float = Field(PAPER_BETA0_DEG, gt=0, lt=180,
                                  description="the paper's β0, a starting guess only: β0 is solved")


class Correction(_Strict):
    state: Literal["H", "xi", "lambda", "V", "gamma", "A"]
    inputs: list[Literal["alpha", "H", "V", "beta", "gamma", "A", "xi", "lambda", "q", "tau"]] = Field(min_length=1)


class Integrator(_Strict):
    stages: int = Field(STAGES, ge=1, le=7)
    reduction: Literal["baumgarte", "index2"] = REDUCTION
    dt_s: float = Field(DT_S, gt=0, le=60)


class ModelDescription(_Strict):
    """The model description document (``schema_version`` 1)."""

    schema_version: Literal[1] = SCHEMA_VERSION
    name: str = Field("paper", min_length=1, max_length=200)
    model: Literal["reentry"] = "reentry"
    description: str = "The reentry vehicle of the paper (docs/vehicle.md), nominal aerodynamics"
    physics: Physics = Physics()
    constants: Constants = Constants()
    initial_state: InitialState = InitialState()
    modules: dict[str, dict] = Field(default_factory=lambda: {k: v.to_dict() for k, v in default_modules().items()})
    corrections: list[Correction] = Field(default_factory=list)
    integrator: Integrator = Integrator()
    observation_offsets: dict[str, float] = Field(default_factory=dict,
                                                  description="constant sensor offsets, channel -> value (boundary units)")

    @field_validator("modules")
    @classmethod
    def _modules_are_buildable(cls, v: dict[str, dict]) -> dict[str, dict]:
        for slot, d in v.items():
            if not isinstance(d, dict):
                raise ValueError(f"modules.{slot} must be an object")
            if d.get("kind") == "law" and d.get("law") not in LAWS:
                raise ValueError(f"modules.{slot}.law {d.get('law')!r} unknown; allowed: {sorted(LAWS)}")
            try:
                module_from_dict(d)
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"modules.{slot}: {exc}") from exc
        return v

    @field_validator("observation_offsets")
    @classmethod
    def _known_channels(cls, v: dict[str, float]) -> dict[str, float]:
        allowed = {s.column for s in STATES} | {"beta_deg"}
        for k, x in v.items():
            if k not in allowed:
                raise ValueError(f"observation_offsets: unknown channel {k!r}; allowed: {sorted(allowed)}")
            if not np.isfinite(x):
                raise ValueError(f"observation_offsets.{k} must be finite")
        return v

    @model_validator(mode="after")
    def _slots_exist(self) -> "ModelDescription":
        allowed = {"lift_coefficient", "drag_coefficient", "atmosphere_density"} | {
            f"correction_{c.state}" for c in self.corrections}
        unknown = set(self.modules) - allowed
        if unknown:
            raise ValueError(f"modules: unknown slot(s) {sorted(unknown)}; slots: {sorted(allowed)}")
        return self


class DescriptionError(ValueError):
    """A model description that does not validate; ``field`` names the first offending field."""

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field


def parse_description(data: dict | str | bytes | Path) -> ModelDescription:
    """Validate a description (dict, JSON text or path) or raise :class:`DescriptionError`."""
    try:
        if isinstance(data, Path) or (isinstance(data, str) and not data.lstrip().startswith("{")):
            data = Path(data).read_text()
        if isinstance(data, (str, bytes)):
            data = json.loads(data)
        return ModelDescription.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise DescriptionError(f"model description: {loc or 'document'}: {err['msg']}", loc or None) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise DescriptionError(f"model description: cannot read JSON: {exc}") from None


def default_description() -> ModelDescription:
    """The paper's scenario."""
    return ModelDescription()


def build_model(desc: ModelDescription) -> tuple[DAEModel, Setup]:
    """The model and its run setup from a validated description."""
    physics = ReentryPhysics(
        earth_rotation=desc.physics.earth_rotation, gravity=desc.physics.gravity, baumgarte=desc.physics.baumgarte,
        actuator_lag=desc.physics.actuator_lag,
        corrections=tuple((c.state, tuple(c.inputs)) for c in desc.corrections))
    consts = {CONSTANT_FIELDS[k]: v for k, v in desc.constants.model_dump().items()}
    consts["t0"] = desc.initial_state.t0_s
    slot_inputs = {"lift_coefficient": 1, "drag_coefficient": 1, "atmosphere_density": 1}
    slot_inputs.update({f"correction_{c.state}": len(c.inputs) for c in desc.corrections})
    modules = {k: module_from_dict(v, slot_inputs.get(k)) for k, v in desc.modules.items()}
    model = reentry_model(physics, modules=modules, constants=consts)
    st = desc.initial_state
    y0 = np.array([getattr(st, v.column) / v.scale for v in STATES] + [np.nan] * (model.n_y - len(STATES)))
    setup = Setup(st.t0_s, y0, desc.integrator.dt_s, desc.integrator.stages, desc.integrator.reduction,
                  np.array([st.beta_guess_deg * DEG]), dict(desc.observation_offsets))
    return model, setup


def describe_model(model: DAEModel, setup: Setup, *, name: str, description: str = "",
                   base: ModelDescription | None = None) -> ModelDescription:
    """A description of ``model`` as it is now (module weights, constants, initial state)."""
    base = base or default_description()
    return parse_description(trained_document(model, setup, name=name, description=description,
                                              base=base.model_dump(mode="json")))


def save_description(desc: ModelDescription, path: str | Path) -> Path:
    """Write JSON atomically (floats with repr precision, so weights round-trip exactly)."""
    return write_document(desc.model_dump(mode="json"), path)
