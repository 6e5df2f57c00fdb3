"""qlog.io.ros.cdr: columns of one topic decoded under several message definitions are merged."""

from __future__ import annotations

import numpy as np
import pytest

from qlog.errors import QlogError
from qlog.io.ros.cdr import Strings, _merge


def test_numbers_of_different_widths_are_padded_with_nan() -> None:
    parts = [(np.array([0, 2]), {"x": np.array([[1.0], [2.0]])}), (np.array([1]), {"x": np.array([[3.0, 4.0]])})]
    out = _merge(3, parts, ["x"])["x"]
    np.testing.assert_array_equal(out, [[1.0, np.nan], [3.0, 4.0], [2.0, np.nan]])


def test_strings_are_interned_across_definitions() -> None:
    parts = [(np.array([0]), {"f": Strings(("a",), np.array([0]))}),
             (np.array([1, 2]), {"f": Strings(("b", "a"), np.array([0, 1]))})]
    out = _merge(3, parts, ["f"])["f"]
    assert isinstance(out, Strings)
    assert [out.values[i] for i in out.index] == ["a", "b", "a"]


def test_text_in_one_definition_and_numbers_in_another_is_an_error() -> None:
    parts = [(np.array([0]), {"f": Strings(("a",), np.array([0]))}), (np.array([1]), {"f": np.array([1.0])})]
    with pytest.raises(QlogError, match="field f: text in one message definition and numbers in another"):
        _merge(2, parts, ["f"])
