"""pneuid.tables: each check of a TOML table refuses what it should, with one line naming file, key and problem."""

from __future__ import annotations

from dataclasses import FrozenInstanceError, dataclass
from functools import partial
from typing import Any

import pytest

from pneuid import tables
from pneuid.errors import InputError

SRC = "f.toml"


def _refused(call: Any, *args: Any, **kw: Any) -> InputError:
    with pytest.raises(InputError) as exc:
        call(*args, **kw)
    assert "\n" not in str(exc.value) and str(exc.value).startswith(f"{SRC}: ")
    return exc.value


@dataclass(frozen=True)
class _Part:
    mass_kg: float = 1.0
    enabled: bool = True
    count: int = 3
    label: str = "a"
    bias: tuple[float, float] = (0.0, 1.0)


def test_key_joins_table_and_key() -> None:
    assert tables.key("geometry", "mass_kg") == "geometry.mass_kg"
    assert tables.key("", "preset") == "preset"
    assert tables.key("valves", 2) == "valves[2]"


def test_shown_is_short_and_on_one_line() -> None:
    assert tables.shown("x\ny") == "'x\\ny'"
    assert tables.shown({"a": 1}) == "a table" and tables.shown([1, 2]) == "a list"
    long = tables.shown("z" * 100)
    assert len(long) == 40 and long.endswith("...")


@pytest.mark.parametrize("value", [True, "1.0", None, float("nan"), float("inf"), 10**400, [1.0]])
def test_as_float_refuses_what_is_no_finite_number(value: Any) -> None:
    assert tables.as_float(value) is None


def test_as_float_takes_ints_and_floats() -> None:
    assert tables.as_float(3) == 3.0 and isinstance(tables.as_float(3), float)
    assert tables.as_float(-2.5) == -2.5


def test_unknown_key_names_the_first_sorted_and_lists_the_rest() -> None:
    err = _refused(tables.check_keys, {"b": 1, "zz": 2, "yy": 3}, ["b", "a"], SRC, "t")
    assert err.field == "t.yy" and err.problem == "unknown key (expected one of: a, b)"
    err = _refused(tables.check_keys, {"x": 1}, {"a"}, SRC, "", what="section")
    assert err.field == "x" and err.problem == "unknown section (expected one of: a)"
    tables.check_keys({"a": 1}, {"a", "b"}, SRC, "t")  # a known key passes


def test_a_document_must_be_a_table() -> None:
    assert tables.document({"a": 1}, SRC) == {"a": 1}
    err = _refused(tables.document, [1, 2], SRC)
    assert err.field is None and str(err) == f"{SRC}: must be a TOML table"


def test_table_refuses_what_is_no_table() -> None:
    assert tables.table({"a": 1}, SRC, "t") == {"a": 1}
    assert _refused(tables.table, None, SRC, "t", required=True).problem == "missing table"
    assert _refused(tables.table, None, SRC, "t").problem == "must be a table, got None"
    assert _refused(tables.table, [1], SRC, "t").problem == "must be a table, got a list"


@pytest.mark.parametrize(("value", "bounds", "problem"), [
    ("ten", {}, "must be a finite number, got 'ten'"),
    (True, {}, "must be a finite number, got True"),
    (float("nan"), {}, "must be a finite number, got nan"),
    (10**400, {}, "must be a finite number, got 1000000000000000000000000000000000000..."),
    (0.0, {"gt": 0.0}, "must be positive, got 0"),
    (-1.0, {"ge": 0.0}, "must not be negative, got -1"),
    (1.0, {"gt": 1.0}, "must be > 1, got 1"),
    (0.5, {"ge": 1.0}, "must be >= 1, got 0.5"),
    (180.0, {"lt": 180.0}, "must be < 180, got 180"),
    (2.0, {"le": 1.5}, "must be <= 1.5, got 2"),
    (1e6, {"limit": 1e3}, "1e+06 is beyond the plausible limit 1000"),
])
def test_number_refuses_each_bound(value: Any, bounds: dict[str, float], problem: str) -> None:
    err = _refused(tables.number, value, SRC, "t.x", **bounds)
    assert err.field == "t.x" and err.problem == problem


def test_number_keeps_values_on_the_allowed_side() -> None:
    assert tables.number(3, SRC, "x", gt=0.0, lt=180.0) == 3.0
    assert tables.number(0.0, SRC, "x", ge=0.0, le=0.0) == 0.0
    assert tables.number(1e3, SRC, "x", limit=1e3) == 1e3


def test_whole_numbers() -> None:
    assert tables.whole(4, SRC, "n") == 4 and tables.whole(4.0, SRC, "n") == 4
    assert isinstance(tables.whole(4.0, SRC, "n"), int)
    assert _refused(tables.whole, 2.5, SRC, "n").problem == "must be a whole number, got 2.5"
    assert _refused(tables.whole, 0, SRC, "n", 1, 64).problem == "must be a whole number in 1..64, got 0"
    assert _refused(tables.whole, float("inf"), SRC, "n").problem == "must be a whole number, got inf"
    assert _refused(tables.whole, True, SRC, "n").problem == "must be a whole number, got True"


def test_boolean_string_choice() -> None:
    assert tables.boolean(False, SRC, "b") is False
    assert _refused(tables.boolean, 1, SRC, "b").problem == "must be true or false, got 1"
    assert tables.string("", SRC, "s") == ""
    assert _refused(tables.string, "  ", SRC, "s", non_empty=True).problem == "must be a non-empty string, got '  '"
    assert _refused(tables.string, 5, SRC, "s").problem == "must be a string, got 5"
    assert tables.choice("b", SRC, "c", ("a", "b")) == "b"
    assert _refused(tables.choice, "z", SRC, "c", ("a", "b")).problem == "must be one of a, b, got 'z'"
    assert _refused(tables.choice, ["a"], SRC, "c", ("a", "b")).problem == "must be one of a, b, got a list"


def test_numbers_and_bounds_pairs() -> None:
    assert tables.numbers([1, 2.5, 3], SRC, "v", 3) == (1.0, 2.5, 3.0)
    assert _refused(tables.numbers, [1.0], SRC, "v", 2).problem == "must be a list of 2 numbers, got a list"
    assert _refused(tables.numbers, 5.0, SRC, "v", 2).problem == "must be a list of 2 numbers, got 5.0"
    err = _refused(tables.numbers, [1.0, "x"], SRC, "v", 2)
    assert err.field == "v[1]" and err.problem == "must be a finite number, got 'x'"
    err = _refused(tables.numbers, [1.0, -1.0], SRC, "v", 2, gt=0.0)
    assert err.field == "v[1]" and err.problem == "must be positive, got -1"
    assert tables.bounds_pair([0.1, 1], SRC, "r", gt=0.0) == (0.1, 1.0)
    err = _refused(tables.bounds_pair, [0.9, 0.2], SRC, "r")
    assert err.field == "r" and err.problem == "low must be below high, got [0.9, 0.2]"


def test_take_required_optional_and_checked() -> None:
    t = {"a": 2.0, "s": "x"}
    assert tables.take(t, "a", SRC, "t", gt=0.0) == 2.0
    assert tables.take(t, "b", SRC, "t", default=7) == 7
    err = _refused(tables.take, t, "b", SRC, "t")
    assert err.field == "t.b" and err.problem == "missing"
    assert _refused(tables.take, t, "a", SRC, "t", gt=5.0).field == "t.a"
    assert tables.take(t, "s", SRC, "t", tables.choice, options=("x",)) == "x"


def test_build_a_frozen_dataclass_from_a_table() -> None:
    built = tables.build(_Part, {"mass_kg": 2, "count": 5.0, "bias": [1, -1]}, SRC, "part")
    assert built == _Part(mass_kg=2.0, count=5, bias=(1.0, -1.0))
    assert isinstance(built.mass_kg, float) and isinstance(built.count, int)
    with pytest.raises(FrozenInstanceError):
        built.mass_kg = 3.0  # type: ignore[misc]
    # keys the table does not give keep the base's values, not the class defaults
    base = _Part(mass_kg=9.0, label="b")
    assert tables.build(_Part, {"count": 1}, SRC, "part", base) == _Part(mass_kg=9.0, count=1, label="b")


@pytest.mark.parametrize(("data", "field", "problem"), [
    ({"mas_kg": 1.0}, "part.mas_kg", "unknown key (expected one of: bias, count, enabled, label, mass_kg)"),
    ({"mass_kg": "1"}, "part.mass_kg", "must be a finite number, got '1'"),
    ({"enabled": 1}, "part.enabled", "must be true or false, got 1"),
    ({"count": 2.5}, "part.count", "must be a whole number, got 2.5"),
    ({"label": 3}, "part.label", "must be a string, got 3"),
    ({"bias": [1.0]}, "part.bias", "must be a list of 2 numbers, got a list"),
    ({"bias": [1.0, float("inf")]}, "part.bias[1]", "must be a finite number, got inf"),
    (5, "part", "must be a table, got 5"),
])
def test_build_refuses_each_bad_value_by_the_type_of_its_default(data: Any, field: str, problem: str) -> None:
    err = _refused(tables.build, _Part, data, SRC, "part")
    assert err.field == field and err.problem == problem


def test_build_uses_the_checks_it_is_given() -> None:
    checks = {"mass_kg": partial(tables.number, gt=0.0), "label": partial(tables.choice, options=("a", "b"))}
    assert tables.build(_Part, {"mass_kg": 2.0, "label": "b"}, SRC, "p", checks=checks).label == "b"
    assert _refused(tables.build, _Part, {"mass_kg": 0.0}, SRC, "p", checks=checks).problem == "must be positive, got 0"
    assert _refused(tables.build, _Part, {"label": "c"}, SRC, "p", checks=checks).problem == \
        "must be one of a, b, got 'c'"


def test_build_without_a_check_for_a_field_is_a_programming_error() -> None:
    @dataclass(frozen=True)
    class Odd:
        x: Any = None

    with pytest.raises(TypeError, match="no check"):
        tables.build(Odd, {"x": 1}, SRC, "odd")


@pytest.mark.parametrize("reader", ["plant", "spec", "controller"])
def test_the_three_readers_say_the_same_things_in_the_same_words(reader: str) -> None:
    from pneuid.config import plant_from_dict
    from pneuid.control.cascade import conventional, controller_from_dict
    from pneuid.tuning.spec import spec_from_dict

    read, good, table, number, flag = {
        "plant": (plant_from_dict, {}, "geometry", "mass_kg", ("structure", "mode_enabled")),
        "spec": (spec_from_dict, {}, "pressure", "phase_margin_deg", ("pressure", "lead")),
        "controller": (controller_from_dict, conventional().to_dict(), "position", "kp_N_m",
                       ("controller", "feedforward")),
    }[reader]

    def refused(edit: dict[str, dict[str, Any]]) -> InputError:
        doc = {k: dict(v) if isinstance(v, dict) else v for k, v in good.items()}
        for t, kv in edit.items():
            doc.setdefault(t, {}).update(kv)
        return _refused(read, doc, SRC)

    err = refused({table: {"colour": 1}})
    assert err.field == f"{table}.colour" and err.problem.startswith("unknown key (expected one of: ")
    err = refused({table: {number: "ten"}})
    assert err.field == f"{table}.{number}" and err.problem == "must be a finite number, got 'ten'"
    err = refused({flag[0]: {flag[1]: "yes"}})
    assert err.field == f"{flag[0]}.{flag[1]}" and err.problem == "must be true or false, got 'yes'"
    assert str(_refused(read, [1], SRC)) == f"{SRC}: must be a TOML table"
