"""fmukit.starts: the start-value table a native FMU reads from resources/ (GUID, names, types, starts)."""

from __future__ import annotations

import math

import pytest

from fmukit import Var
from fmukit.starts import read_start_data, same_but_starts, start_data

TABLE = [Var("u", "Real", "input", 0.0, "V", "input"), Var("n", "Integer", "parameter", 3, None, "count", 1, 9,
                                                            True, True, structural=True),
         Var("gain", "Real", "parameter", 0.1 + 0.2, None, "not a short decimal"),
         Var("name", "String", "parameter", "paper", None, "a name", structural=True)]


def test_the_table_round_trips_exactly():
    guid, rows = read_start_data(start_data(TABLE, "{abc}"))
    assert guid == "{abc}"
    assert rows == [("u", "Real", 0.0), ("n", "Integer", 3.0), ("gain", "Real", 0.1 + 0.2),
                    ("name", "String", "paper")]
    assert rows[2][2] == 0.30000000000000004  # all 64 bits, not a printed decimal


def test_only_start_values_may_differ_for_one_binary():
    moved = [TABLE[0], Var("n", "Integer", "parameter", 7, None, "other text", 1, 9, True, True, structural=True),
             *TABLE[2:]]
    assert same_but_starts(TABLE, moved) == ""  # descriptions are XML only
    wider = [TABLE[0], Var("n", "Integer", "parameter", 3, None, "count", 1, math.inf, True, True,
                           structural=True), *TABLE[2:]]
    assert same_but_starts(TABLE, wider) == "variable 'n': hi 9 against inf"
    assert same_but_starts(TABLE, TABLE[:3]) == "4 variables against 3"


def test_values_that_do_not_fit_are_refused():
    with pytest.raises(ValueError, match="GUID '.*' is 70 bytes; at most 63 fit"):
        start_data(TABLE, "x" * 70)
    long = [*TABLE[:3], Var("name", "String", "parameter", "p" * 64, None, "a name")]
    with pytest.raises(ValueError, match="start value of 'name' 'p+' is 64 bytes; at most 63 fit"):
        start_data(long, "{abc}")
    with pytest.raises(ValueError, match="trailing bytes"):
        read_start_data(start_data(TABLE, "{abc}") + b"\0")
