"""Hostile configuration values end in one ConfigError naming field, value and rule, never in
a traceback from deep inside a model: every number of every section has a finite range and
refuses NaN, infinity, booleans and numeric strings; unreadable files are named."""

from __future__ import annotations

import math
import os
import typing
from typing import Any

import pytest
from pydantic import BaseModel, Field
from pydantic.fields import FieldInfo

from resilient_hems.config import (
    ConfigError,
    ScenarioConfig,
    load_config,
    parse_config,
    to_toml,
)
from resilient_hems.config_fields import Section, num_field, numeric_range


def _walk(cls: type[BaseModel], keys: tuple[Any, ...]) -> list[tuple[tuple[Any, ...], str,
                                                                      FieldInfo]]:
    """(keys of the section in model_dump(), field name, field) of every number field."""
    out = []
    for name, field in cls.model_fields.items():
        ann = field.annotation
        args = typing.get_args(ann)
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += _walk(ann, (*keys, name))
        elif typing.get_origin(ann) is list and issubclass(args[0], BaseModel):
            out += _walk(args[0], (*keys, name, 0))  # the first entry stands for all
        elif ann in (int, float):
            out.append((keys, name, field))
    return out


NUMBER_FIELDS = _walk(ScenarioConfig, ())
IDS = [".".join(map(str, (*keys, name))) for keys, name, _ in NUMBER_FIELDS]


def _with(keys: tuple[Any, ...], name: str, value: Any) -> dict[str, Any]:
    data = ScenarioConfig().model_dump()
    section = data
    for k in keys:
        section = section[k]
    section[name] = value
    return data


def _error(keys: tuple[Any, ...], name: str, value: Any) -> str:
    with pytest.raises(ConfigError) as err:
        parse_config(_with(keys, name, value), "test.toml")
    return str(err.value)


def test_the_walk_finds_every_section():
    sections = {keys for keys, _, _ in NUMBER_FIELDS}
    assert {("battery",), ("house",), ("fridge",), ("loads", "secondary", 0), ("faults",),
            ("simulation",), ("supervisor",), ("controller",), ("pv",), ("site",),
            ("inverter",)} <= sections
    assert len(NUMBER_FIELDS) > 70


def test_every_field_is_a_known_kind():
    """A number hidden in another annotation (``float | None``) would escape the walk."""
    def check(cls: type[BaseModel]) -> None:
        for name, field in cls.model_fields.items():
            ann = field.annotation
            args = typing.get_args(ann)
            if isinstance(ann, type) and issubclass(ann, BaseModel):
                check(ann)
            elif typing.get_origin(ann) is list:
                check(args[0])
            else:
                assert ann in (int, float, str, bool) or typing.get_origin(ann) is typing.Literal \
                    or (isinstance(ann, type) and issubclass(ann, str)) \
                    or ann.__name__ == "datetime", f"{cls.__name__}.{name}: {ann}"
    check(ScenarioConfig)


@pytest.mark.parametrize(("keys", "name", "field"), NUMBER_FIELDS, ids=IDS)
def test_every_number_has_a_finite_range_and_refuses_non_finite_values(keys, name, field):
    dotted = ".".join(map(str, (*keys, name)))
    bounds = numeric_range(field)
    assert bounds is not None, f"{dotted} has no range"
    lo, _, hi, _ = bounds
    assert math.isfinite(lo) and math.isfinite(hi) and lo < hi, dotted
    for value, shown in ((math.nan, "nan"), (math.inf, "inf"), (-math.inf, "-inf")):
        assert f"{dotted} = {shown}: not a finite number" in _error(keys, name, value)


@pytest.mark.parametrize(("keys", "name", "field"), NUMBER_FIELDS, ids=IDS)
def test_every_number_refuses_values_outside_its_range(keys, name, field):
    dotted = ".".join(map(str, (*keys, name)))
    lo, lo_open, hi, hi_open = numeric_range(field)
    delta = 1 if field.annotation is int else 1e-6 * max(abs(lo), abs(hi), 1.0)
    below = lo if lo_open else lo - delta
    above = hi if hi_open else hi + delta
    assert "should be greater than" in _error(keys, name, below), dotted
    assert "should be less than" in _error(keys, name, above), dotted


@pytest.mark.parametrize(("keys", "name", "field"), NUMBER_FIELDS, ids=IDS)
def test_every_number_accepts_its_bounds(keys, name, field):
    """The ends of the range pass the field's own rule (rules between fields may still
    object, e.g. min_energy_wh at the top of its range is not below capacity_wh)."""
    lo, lo_open, hi, hi_open = numeric_range(field)
    is_int = field.annotation is int
    first = (lo + 1 if is_int else math.nextafter(lo, hi)) if lo_open else lo
    last = (hi - 1 if is_int else math.nextafter(hi, lo)) if hi_open else hi
    for value in (first, last):
        try:
            parse_config(_with(keys, name, field.annotation(value)))
        except ConfigError as err:
            dotted = ".".join(map(str, (*keys, name)))
            assert "should be" not in str(err), (dotted, value, str(err))


@pytest.mark.parametrize(("keys", "name", "field"), NUMBER_FIELDS, ids=IDS)
def test_every_number_refuses_booleans_and_strings(keys, name, field):
    dotted = ".".join(map(str, (*keys, name)))
    lo, _, hi, _ = numeric_range(field)
    inside = field.annotation((lo + hi) / 2)
    assert f"{dotted} = true: should be a valid" in _error(keys, name, True)
    assert f'{dotted} = "{inside}": should be a valid' in _error(keys, name, str(inside))


def test_a_number_field_without_a_range_cannot_be_declared():
    with pytest.raises(TypeError, match="declare number fields with num_field"):
        class Unbounded(Section):
            x: float = Field(1.0, gt=0)
    with pytest.raises(TypeError, match="declare number fields with num_field"):
        class Optional(Section):
            x: float | None = Field(None, ge=0, le=1)
    with pytest.raises(TypeError, match="declare number fields with num_field"):
        class Infinite(Section):
            x: float = Field(1.0, ge=0, le=math.inf, strict=True, allow_inf_nan=False)

    class Bounded(Section):
        x: float = num_field(1.0, 0, 2, "x [-]")

    assert Bounded(x=2).x == 2.0


def test_config_show_states_the_range_of_every_number():
    text = to_toml(ScenarioConfig())
    for _, name, _ in NUMBER_FIELDS:
        lines = [line for line in text.splitlines() if line.startswith(f"{name} = ")]
        assert lines and all(", range [" in line or ", range (" in line for line in lines), name


@pytest.mark.parametrize(
    ("section", "values"),
    [
        ("fridge", {"capacitance_j_per_c": math.inf}),
        ("house", {"c_air_j_per_c": math.inf}),
        ("house", {"r_wall_c_per_w": 1e-300}),
        ("house", {"appliance_gain_w": math.inf}),
        ("battery", {"capacity_wh": math.inf, "initial_energy_wh": 5400.0}),
        ("battery", {"capacity_wh": 1e300}),
        ("battery", {"capacity_wh": 1e8, "initial_energy_wh": 1e8}),
    ],
)
def test_the_values_seen_in_the_issue_are_refused(section, values):
    with pytest.raises(ConfigError) as err:
        parse_config({section: values}, "test.toml")
    assert f"{section}.{next(iter(values))} = " in str(err.value)


def test_a_100_kwh_battery_is_accepted():
    cfg = ScenarioConfig().updated(battery={"capacity_wh": 100_000, "initial_energy_wh": 100_000})
    assert cfg.battery.capacity_wh == 100_000.0


def test_a_file_that_is_not_utf8_is_named(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[weather]\npath = "météo.csv"\n'.encode("latin-1"))
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(path) in str(err.value) and "is not UTF-8 text" in str(err.value)
    path.write_bytes(b"\xff\xfe[\x00p\x00v\x00]\x00")  # UTF-16, as some editors save
    with pytest.raises(ConfigError, match="is not UTF-8 text"):
        load_config(path)


def test_a_utf8_file_with_a_byte_order_mark_is_read(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf[pv]\nn_panels = 4\n")
    assert load_config(path).pv.n_panels == 4


def test_an_over_long_weather_path_is_refused_with_a_short_message():
    with pytest.raises(ConfigError) as err:
        parse_config({"weather": {"path": "x" * 10_000}}, "test.toml")
    message = str(err.value)
    assert "weather.path = " in message and "at most 4096 characters" in message
    assert "(10002 characters)" in message and len(message) < 300
    assert parse_config({"weather": {"path": "x" * 4096}}).weather.path == "x" * 4096


def test_the_command_line_names_an_unreadable_file(tmp_path):
    runner = pytest.importorskip("typer.testing").CliRunner()
    app = pytest.importorskip("resilient_hems.cli").app
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'[weather]\npath = "m\xe9t\xe9o.csv"\n')
    res = runner.invoke(app, ["config", "show", "--config", str(path)])
    assert res.exit_code == 2
    assert "is not UTF-8 text" in res.output and "Traceback" not in res.output


# --------------------------------------------------------------------------------------------
# what --config names: only a regular file, of bounded size and nesting (issue 18)
# --------------------------------------------------------------------------------------------


def _config_error(path, no_hang) -> str:
    with no_hang(10), pytest.raises(ConfigError) as err:
        load_config(path)
    return str(err.value)


def test_a_fifo_as_config_is_refused_without_waiting_for_a_writer(tmp_path, no_hang):
    fifo = tmp_path / "scenario.toml"
    os.mkfifo(fifo)
    msg = _config_error(fifo, no_hang)
    assert msg == (f"cannot read configuration {fifo}: it is a FIFO (named pipe), not a regular "
                   "file; give the path of a scenario TOML (hems config show writes one)")


def test_a_directory_as_config_is_refused(tmp_path, no_hang):
    # (/dev/zero, which the old reader read until memory ran out, is tested in a child
    # process with bounded memory: test_hems_ends_on_a_fifo_or_dev_zero_as_config)
    assert f"{tmp_path}: it is a directory, not a regular file" in _config_error(
        tmp_path, no_hang)


def test_a_config_larger_than_the_limit_is_refused_by_its_size(tmp_path):
    from resilient_hems.config import MAX_CONFIG_BYTES

    assert MAX_CONFIG_BYTES == 1 << 20
    assert len(to_toml(ScenarioConfig()).encode()) < MAX_CONFIG_BYTES // 64
    path = tmp_path / "big.toml"
    path.write_text("[pv]\nn_panels = 4\n" + "# comment\n" * 200_000)  # 2 MB of comments
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(err.value) == (
        f"cannot read configuration {path}: the file is 1.9 MiB, more than the limit of 1 MiB "
        "for a scenario TOML (MAX_CONFIG_BYTES; hems config show writes about 8 KB); check "
        "that it names a scenario TOML")
    path.write_text("[pv]\nn_panels = 4\n" + "#" * (MAX_CONFIG_BYTES - 30) + "\n")
    assert load_config(path).pv.n_panels == 4  # just below the limit: read


@pytest.mark.parametrize("value", ["[" * 100_000 + "]" * 100_000,
                                   "{a = " * 20_000 + "1" + "}" * 20_000],
                         ids=["arrays", "inline_tables"])
def test_toml_nested_too_deeply_is_one_config_error(tmp_path, value):
    path = tmp_path / "deep.toml"
    path.write_text(f"[pv]\nn_panels = {value}\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(err.value) == (
        f"{path}: arrays or inline tables nested too deeply to be read (past Python's "
        "recursion limit); a scenario TOML needs only a few levels, check the file")


def test_toml_nested_within_the_limit_is_a_field_error(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("[pv]\nn_panels = " + "[" * 300 + "]" * 300 + "\n")
    with pytest.raises(ConfigError, match=r"pv\.n_panels = \[\[\[.*should be a valid integer"):
        load_config(path)


def test_the_command_line_refuses_deep_nesting_and_a_directory_in_one_line(tmp_path):
    runner = pytest.importorskip("typer.testing").CliRunner()
    app = pytest.importorskip("resilient_hems.cli").app
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    for config, needle in ((deep, "nested too deeply"), (tmp_path, "it is a directory")):
        res = runner.invoke(app, ["simulate", "--config", str(config), "--out",
                                  str(tmp_path / "o")])
        assert res.exit_code == 2, res.output
        assert res.output.count("error:") == 1 and needle in " ".join(res.output.split())
        assert "Traceback" not in res.output
        assert res.exception is None or isinstance(res.exception, SystemExit)


@pytest.mark.parametrize("kind", ["fifo", "dev_zero"])
def test_hems_ends_on_a_fifo_or_dev_zero_as_config(tmp_path, run_hems, kind):
    # in a child process: the old reader hung on the FIFO and read /dev/zero until memory ran
    # out (here: until its 1 GiB of address space did)
    if kind == "fifo":
        path = tmp_path / "scenario.toml"
        os.mkfifo(path)
    else:
        path = "/dev/zero"
    res = run_hems("config", "show", "--config", str(path), timeout=30, max_memory=1 << 30)
    assert res.returncode == 2, res.stderr[-2000:]
    assert res.stderr.count("error:") == 1 and "Traceback" not in res.stderr
    kind_text = "a FIFO (named pipe)" if kind == "fifo" else "a character device"
    assert f"it is {kind_text}, not a regular file" in " ".join(res.stderr.split())
