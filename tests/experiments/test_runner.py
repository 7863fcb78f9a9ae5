"""densephys.experiments.runner: the table an experiment logs to wandb."""

from __future__ import annotations

import pytest

from densephys.experiments.runner import first_table


def test_first_table_stops_at_the_blank_line_before_a_second_table():
    """The exploration's lines hold its D_err table, a blank line and the downstream table (other
    columns): the logged table is the first one alone (a wandb table refuses rows of other widths)."""
    lines = ["| reader | k=0 | k=1 |", "|---|---|---|", "| random | 9.9 | 6.4 |", "| information | 9.9 | 4.8 |", "",
             "| task | reader | m |", "|---|---|---|", "| novel | ideal | 0.010 |"]
    header, rows = first_table(lines)
    assert header == ["reader", "k=0", "k=1"]
    assert rows == [["random", "9.9", "6.4"], ["information", "9.9", "4.8"]]
    assert first_table(["intro", *lines[:3]]) == (header, [["random", "9.9", "6.4"]])
    with pytest.raises(ValueError, match="no markdown table"):
        first_table(["just text", ""])
