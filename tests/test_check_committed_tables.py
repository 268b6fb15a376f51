"""scripts/check_committed_tables.py: which cells of a rerun table differ from the committed one."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "check_committed_tables.py"


def _module():
    spec = importlib.util.spec_from_file_location("check_committed_tables", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_timing_cells_are_ignored_and_other_cells_reported(tmp_path):
    check = _module()
    old, new = tmp_path / "old.csv", tmp_path / "new.csv"
    old.write_text("agent,ctg_error,train_s,metric,value\na,0.39,31.7,fit time (s),2.0\nb,0.5,1.0,error,3.0\n")
    new.write_text("agent,ctg_error,train_s,metric,value\na,0.39,10.0,fit time (s),9.0\nb,0.4,1.0,error,3.0\n")
    assert check.differing_cells(old, new) == ["row 1 ctg_error: 0.5 -> 0.4"]
    new.write_text("agent,ctg_error,train_s,metric,value\na,0.39,10.0,fit time (s),9.0\n")
    assert check.differing_cells(old, new) == ["2 rows committed, 1 rerun"]


def test_every_check_names_a_committed_table():
    check = _module()
    for name, (folder, bench, _) in check.CHECKS.items():
        assert (SCRIPT.parent.parent / "docs" / folder / "table.csv").is_file(), name
        assert bench and not bench[0].startswith("-"), name
