"""The commands' JSON: plain values, a line per key in the first levels, rows on one line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from jaxknn.report.json_file import json_ready, json_text


def test_json_text_reads_back_as_its_values_with_undefined_as_null():
    payload = {"a": {"b": {"c": {"d": [1, 2]}}}, "rows": [[0.5, math.nan], [True, False]],
               "path": Path("/x/y.h5"), "n": np.int64(3), "inf": math.inf,
               "mixed": [1, 2.5]}  # fmt: skip
    text = json_text(json_ready(payload))
    assert json.loads(text) == {"a": {"b": {"c": {"d": [1, 2]}}}, "rows": [[0.5, None],
                                [True, False]], "path": "/x/y.h5", "n": 3, "inf": None,
                                "mixed": [1, 2.5]}  # fmt: skip
    lines = text.splitlines()
    assert lines[0] == "{" and lines[1] == '  "a": {' and '      "c": {"d": [1, 2]}' in lines
    assert '  "rows": [[0.5, null], [true, false]],' in lines  # a row on one line
