"""The one TOML reader and the one validation-error format of quadlab's files (scenarios,
studies, gains, vehicles): every message names the file and the field.
"""

from __future__ import annotations

import sys
import typing
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ValidationError,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib



def read_text(path: Path, what: str, error: type[Exception],
              max_bytes: int = 10_000_000) -> str:
    """A file's text as UTF-8, or ``error`` naming the file (missing, unreadable, binary,
    larger than ``max_bytes``).
    """
    try:
        if path.stat().st_size > max_bytes:
            raise error(f"{path}: {path.stat().st_size} bytes; a {what} is at most "
                        f"{max_bytes / 1e6:g} MB")
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise error(f"{path}: a folder, not a {what}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a text file (not valid UTF-8 at byte {exc.start}); a {what} "
                    "is TOML text") from None
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror or exc}") from None


def read_toml(path: str | Path, what: str, error: type[Exception],
              max_bytes: int = 10_000_000) -> dict[str, Any]:
    """Read and parse a TOML file; any problem is ``error`` naming the file (the one TOML
    reader of quadlab's scenario, study, gains and vehicle files).
    """
    path = Path(path)
    return parse_toml(read_text(path, what, error, max_bytes), str(path), error)


def parse_toml(text: str, origin: str, error: type[Exception]) -> dict[str, Any]:
    """Parse TOML text, or ``error`` naming ``origin`` (invalid, or nested too deeply)."""
    try:
        data: dict[str, Any] = tomllib.loads(text)
        return data
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{origin}: not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{origin}: not valid TOML here: nested too deeply") from None



def _table_model(ann: Any) -> Any:
    """The pydantic model a field's annotation holds (``Model``, ``Model | None``), or None."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for arg in typing.get_args(ann):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg
    return None


def allowed_keys(loc: tuple[Any, ...], root: type[BaseModel]) -> list[str] | None:
    """Field names allowed at a location of the schema ``root``, for 'unknown key' errors.

    Follows tables (``Model``, ``Model | None``) and keyed tables (``dict[Literal[...],
    Model]``, whose keys are the literal's values); None where the schema says nothing.
    """
    model: type[BaseModel] = root
    parts = list(loc[:-1])
    i = 0
    while i < len(parts):
        part = parts[i]
        if part not in model.model_fields:
            return None
        ann = model.model_fields[part].annotation
        if typing.get_origin(ann) is dict:  # a keyed table: [controller.gains.LOOP]
            key_type, value_type = typing.get_args(ann)
            if i + 1 >= len(parts):
                keys = typing.get_args(key_type) if typing.get_origin(key_type) is Literal else ()
                return [str(k) for k in keys] or None
            sub = _table_model(value_type)
            if sub is None:
                return None
            model, i = sub, i + 2
            continue
        sub = _table_model(ann)
        if sub is None:
            return None
        model, i = sub, i + 1
    return list(model.model_fields)


def format_validation_error(exc: ValidationError, where: str, root: type[BaseModel]) -> str:
    """One line per error of ``exc``: ``WHERE: field 'a.b': what is wrong`` (and, for an
    unknown key, the keys allowed there in the schema ``root``).
    """
    lines = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        path = ".".join(str(p) for p in loc) or "(top level)"
        if err["type"] == "extra_forbidden":
            allowed = allowed_keys(loc, root)
            msg = f"unknown key '{loc[-1]}'"
            if allowed:
                msg += f"; allowed keys here: {', '.join(allowed)}"
        elif err["type"] == "not_a_number":  # raised for the model: name the field itself
            key = err.get("ctx", {}).get("key", "")
            path = ".".join(str(p) for p in (*loc, key))
            msg = err["msg"].replace(f"field '{key}' ", "", 1)
        elif err["type"] == "string_pattern_mismatch" and loc[-1] == "name":
            msg = ("an experiment name is also a file name (NAME.csv): 1 to 100 letters, "
                   f"digits, '.', '_' or '-', not starting with '.' or '-'; got "
                   f"{err.get('input')!r:.60}")
        else:
            msg = err["msg"]
        lines.append(f"{where}: field '{path}': {msg}")
    return "\n".join(lines)

