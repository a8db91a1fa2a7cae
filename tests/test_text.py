"""The text helpers every edge shares: one-line messages, JSON without NaN, table figures."""

from __future__ import annotations

import json
import math

from rtctl.core.text import exception_line, first_line, format_figure, json_ready


def test_first_line_strips_and_falls_back():
    assert first_line("  bad value\n  at line 3\n") == "bad value"
    assert first_line("\n\n", "unknown error") == "unknown error"
    assert first_line("") == ""


def test_exception_line_is_the_message_or_the_type():
    assert exception_line(ValueError("no such file\ndetails")) == "no such file"
    assert exception_line(KeyError()) == "KeyError"
    assert exception_line(OSError("   ")) == "OSError"


def test_json_ready_nulls_every_non_finite_float_at_any_depth():
    data = {"a": math.nan, "b": [1.0, math.inf, (-math.inf, 2)], "c": {"d": math.nan, 3: "x"},
            "e": True, "f": None}
    ready = json_ready(data)
    assert ready == {"a": None, "b": [1.0, None, [None, 2]], "c": {"d": None, "3": "x"},
                     "e": True, "f": None}
    json.dumps(ready, allow_nan=False)   # strict JSON: would raise on a NaN left behind


def test_format_figure():
    assert format_figure(None) == "-"
    assert format_figure(math.nan) == "-"
    assert format_figure(math.inf, missing="n/a") == "n/a"
    assert format_figure(1.31749) == "1.317"
    assert format_figure(12345.0) == "1.234e+04"
    assert format_figure(3) == "3"
    assert format_figure("not settled") == "not settled"
