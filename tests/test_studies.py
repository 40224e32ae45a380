"""Study tables: CSV round trip and Markdown layout."""

from __future__ import annotations

import csv

from solver.studies import markdown_table, write_csv


def test_csv_and_markdown(tmp_path):
    rows = [{"case": "a", "value": 0.123456, "n": 3}, {"case": "b", "value": 2.0, "n": 4}]
    path = write_csv(rows, tmp_path / "sub" / "t.csv")
    with open(path) as f:
        back = list(csv.DictReader(f))
    assert [r["case"] for r in back] == ["a", "b"] and float(back[0]["value"]) == 0.123456
    table = markdown_table(rows).splitlines()
    assert table[0] == "| case | value | n |" and table[1] == "|---|---|---|"
    assert table[2] == "| a | 0.123 | 3 |"
    custom = markdown_table(rows, [("value", "v (%)", lambda v: f"{100 * v:.1f}%")])
    assert custom.splitlines()[3] == "| 200.0% |"
