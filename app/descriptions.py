"""Model descriptions at the service boundary: the built-in "paper" model and validation.

Both go through :mod:`semidae.core.models.description` when it is importable; until then a placeholder
keeps the service usable. :func:`paper_description` and :func:`validate_description` are the
only two places that know how core spells this.
"""
from __future__ import annotations

import copy
from functools import lru_cache
from typing import Any

#: Id of the built-in model; always listed, never deletable.
PAPER_ID = "paper"
PAPER_NAME = "Reentry vehicle of the paper (docs/vehicle.md)"

_PLACEHOLDER = {"model": "reentry", "note": "placeholder until semidae.core.models.description is available"}


class DescriptionError(ValueError):
    """An invalid model description; ``errors`` is a list of {loc, msg, type} under the body."""

    def __init__(self, errors: list[dict[str, Any]]):
        super().__init__("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors))
        self.errors = errors


def _core():
    try:
        from semidae.core.models.description import default_description
    except ImportError:
        return None
    return default_description


@lru_cache(maxsize=1)
def _paper_cached() -> dict:
    default_description = _core()
    if default_description is None:
        return dict(_PLACEHOLDER)
    return default_description().model_dump(mode="json")


def paper_description() -> dict:
    """The paper's model as a JSON dict (``semidae.core.models.description.default_description()``); a fresh copy."""
    return copy.deepcopy(_paper_cached())


def validate_description(body: Any) -> dict:
    """Check a description with core's own schema; returns it normalised (JSON dict).

    Raises
    ------
    DescriptionError
        With one entry per problem, ``loc`` relative to the description.
    """
    if not isinstance(body, dict):
        raise DescriptionError([{"loc": [], "msg": "a model description must be a JSON object", "type": "dict_type"}])
    default_description = _core()
    if default_description is None:
        return body
    import pydantic

    cls = type(default_description())
    try:
        return cls.model_validate(body).model_dump(mode="json")
    except pydantic.ValidationError as exc:
        raise DescriptionError(
            [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
        ) from None
    except (ValueError, TypeError) as exc:
        field = getattr(exc, "field", None)
        loc = [p for p in str(field).split(".")] if field else []
        raise DescriptionError([{"loc": loc, "msg": getattr(exc, "message", str(exc)), "type": "value_error"}]) from None
