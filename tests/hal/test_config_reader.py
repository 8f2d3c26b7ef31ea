"""hal.config_reader: the one typed reader of configuration tables (description, faults, sim)."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from hal.config_reader import ConfigReader
from hal.errors import DescriptionError


class _Err(ValueError):
    pass


R = ConfigReader(_Err, prefix="f.toml: ")
DATA = tomllib.loads("""
[a.b]
x_m = 1.5
n = 3
flag = true
name = "can0"
v_m = [1, 2.5, -3]
t1_s = inf
""")
T = DATA["a"]["b"]


def _msg(fn, *args, **kw) -> str:
    with pytest.raises(_Err) as info:
        fn(*args, **kw)
    return str(info.value)


def test_values_of_each_type() -> None:
    assert R.table(DATA, "a.b", allowed=set(T), required={"x_m"}) is T
    assert R.number(T, "x_m", "a.b", "m", lo=0.0, hi=2.0) == 1.5
    assert R.integer(T, "n", "a.b", lo=1, hi=3) == 3
    assert R.boolean(T, "flag", "a.b") is True
    assert R.string(T, "name", "a.b") == "can0"
    assert R.choice(T, "name", "a.b", ["can0", "can1"]) == "can0"
    assert np.array_equal(R.vector(T, "v_m", "a.b", 3, "m"), [1.0, 2.5, -3.0])
    assert R.number(T, "t1_s", "a.b", "s", allow_inf=True) == math.inf
    assert R.array({"k": 1}, "a.c") == [{"k": 1}]


@pytest.mark.parametrize(("call", "expected"), [
    (lambda: R.table(DATA, "a.c"), "f.toml: a.c: missing table"),
    (lambda: R.check_keys(T, "a.b", {"x_m"}), "f.toml: a.b.flag: unknown key (allowed: x_m)"),
    (lambda: R.check_keys(T, "a.b", None, {"y"}), "f.toml: a.b.y: missing key"),
    (lambda: R.check_keys(3, "a.b"), "f.toml: a.b: expected a table, got int"),
    (lambda: R.number(T, "y_m", "a.b", "m"), "f.toml: a.b.y_m: missing (a number in m)"),
    (lambda: R.number(T, "name", "a.b", "N·m"),
     "f.toml: a.b.name: expected a number in N·m, got 'can0'"),
    (lambda: R.number(T, "flag", "a.b"), "f.toml: a.b.flag: expected a number, got True"),
    (lambda: R.number(T, "t1_s", "a.b", "s"), "f.toml: a.b.t1_s: must be finite (s), got inf"),
    (lambda: R.number(T, "x_m", "a.b", "m", hi=1.0), "f.toml: a.b.x_m: must be <= 1.0 m, got 1.5"),
    (lambda: R.number(T, "x_m", "a.b", "m", lo=2.0), "f.toml: a.b.x_m: must be >= 2.0 m, got 1.5"),
    (lambda: R.number({"z": 0.0}, "z", "", "", positive=True), "f.toml: z: must be > 0, got 0.0"),
    (lambda: R.integer(T, "x_m", "a.b"), "f.toml: a.b.x_m: expected an integer, got 1.5"),
    (lambda: R.integer(T, "n", "a.b", lo=4), "f.toml: a.b.n: must be in [4, ∞], got 3"),
    (lambda: R.boolean(T, "n", "a.b"), "f.toml: a.b.n: expected true or false, got 3"),
    (lambda: R.string(T, "n", "a.b"), "f.toml: a.b.n: expected a non-empty string, got 3"),
    (lambda: R.choice(T, "name", "a.b", ["x"]), "f.toml: a.b.name: expected one of 'x', got "
                                               "'can0'"),
    (lambda: R.vector(T, "v_m", "a.b", 2, "m"),
     "f.toml: a.b.v_m: expected 2 numbers in m, got [1, 2.5, -3]"),
    (lambda: R.array(3, "a.c"), "f.toml: a.c: expected an array of tables [[a.c]]"),
])
def test_errors_name_the_dotted_key_and_unit(call, expected: str) -> None:
    assert _msg(call) == expected


def test_the_callers_error_type_is_raised() -> None:
    r = ConfigReader(DescriptionError, prefix="x.toml: ")
    with pytest.raises(DescriptionError, match=r"^x\.toml: k: missing"):
        r.string({}, "k", "")
