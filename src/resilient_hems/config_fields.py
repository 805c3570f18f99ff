"""How a configuration section declares its fields: every number with a finite range, strict
types (true is not 1, "144" is not 144), no NaN or infinity; and how a section is written
back as TOML with each field's description and range as a comment (``hems config show``).
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Any, get_args

from pydantic import BaseModel, ConfigDict, Field
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError


def num_field(default: Any, lo: float, hi: float, description: str, *, lo_open: bool = False,
         hi_open: bool = False) -> Any:
    """A number field with a finite range; the only way a section declares an int or float.

    Strict, so true is not 1 and "144" is not 144 (an int is still a float); NaN and
    infinity fail as "not a finite number" before the range is checked, since NaN fails
    every comparison and would otherwise be reported against whichever bound came first.
    """
    bounds = {"gt" if lo_open else "ge": lo, "lt" if hi_open else "le": hi}
    return Field(default, strict=True, allow_inf_nan=False, description=description, **bounds)


def numeric_range(field: FieldInfo) -> tuple[float, bool, float, bool] | None:
    """(lower, lower is open, upper, upper is open) of a number field, None if unbounded."""
    lo: tuple[float, bool] | None = None
    hi: tuple[float, bool] | None = None
    for m in field.metadata:  # annotated_types Ge, Gt, Le, Lt or Interval: read by attribute
        if getattr(m, "ge", None) is not None:
            lo = (m.ge, False)
        if getattr(m, "gt", None) is not None:
            lo = (m.gt, True)
        if getattr(m, "le", None) is not None:
            hi = (m.le, False)
        if getattr(m, "lt", None) is not None:
            hi = (m.lt, True)
    if lo is None or hi is None:
        return None
    return lo[0], lo[1], hi[0], hi[1]


def _format_number(x: float) -> str:
    """1e7 rather than 10000000 where shorter, but never rounded: 4294967295 stays whole."""
    plain = str(int(x)) if float(x).is_integer() else repr(float(x))
    if x == 0 or 1e-3 <= abs(x) < 1e4:
        return plain
    mantissa, exponent = f"{x:e}".split("e")
    short = f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    return short if len(short) < len(plain) and float(short) == x else plain


def format_range(field: FieldInfo) -> str:
    """``[100, 1e7]``, with ( or ) for an open end."""
    bounds = numeric_range(field)
    if bounds is None:
        return ""
    lo, lo_open, hi, hi_open = bounds
    return (f"{'(' if lo_open else '['}{_format_number(lo)}, "
            f"{_format_number(hi)}{')' if hi_open else ']'}")


def _mentions_number(annotation: Any) -> bool:
    """int or float, also inside ``float | None`` and the like (bool is not a number here)."""
    return annotation in (int, float) or any(map(_mentions_number, get_args(annotation)))


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        # Refuse at import, not in review, a number field declared without num_field.
        super().__pydantic_init_subclass__(**kwargs)
        for name, field in cls.model_fields.items():
            if not _mentions_number(field.annotation):
                continue
            bounds = numeric_range(field)
            strict = any(getattr(m, "strict", None) is True for m in field.metadata)
            finite = any(getattr(m, "allow_inf_nan", None) is False for m in field.metadata)
            if bounds is None or not all(map(math.isfinite, bounds[::2])) or not (
                strict and finite
            ):
                raise TypeError(
                    f"{cls.__name__}.{name}: declare number fields with num_field(...) "
                    "(finite bounds, strict, no NaN or infinity)"
                )


def related_error(field: str, value: Any, rule: str) -> PydanticCustomError:
    """An error of a rule between fields, reported against ``field`` (see _format_errors)."""
    context = {"field": field, "value": value, "rule": rule}
    return PydanticCustomError("related_fields", "{field} ({value}) {rule}", context)


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, datetime):
        return value.isoformat()
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'


def fields_toml(section: BaseModel) -> list[str]:
    lines = []
    for name, field in type(section).model_fields.items():
        value = getattr(section, name)
        line = f"{name} = {toml_value(value)}"
        comment = ", ".join(filter(None, [field.description, _range_note(field)]))
        if comment:
            line += f"  # {comment}"
        lines.append(line)
    return lines


def _range_note(field: FieldInfo) -> str:
    if numeric_range(field) is not None:
        return f"range {format_range(field)}"
    max_length = next((m.max_length for m in field.metadata
                       if getattr(m, "max_length", None) is not None), None)
    return f"at most {max_length} characters" if max_length else ""
