"""Quick run of ``iocgym bench mail-delivery`` (both parts) and its option checks."""

import csv

import pytest

from iocgym.benchmarks.common import BenchmarkConfig


def test_quick_run(tmp_path):
    from iocgym.cli import main

    assert main(["bench", "mail-delivery", "--quick", "--quiet", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "table.csv")))
    clus = [r for r in rows if r["part"] == "clustering"]
    clon = [r for r in rows if r["part"] == "cloner"]
    assert len(clus) == 4 and len(clon) == 5
    for r in clus:
        assert -1.0 <= float(r["ARI mean"]) <= 1.0 and float(r["ARI sd"]) >= 0
    demo = next(r for r in clon if r["method"].startswith("scripted demonstrator"))
    assert [demo[f"mode {m}"] for m in range(3)] == ["1/1", "1/1", "1/1"]  # the layouts are solvable
    thesis = next(r for r in clon if "thesis" in r["method"])
    assert [thesis[f"mode {m}"] for m in range(3)] == ["1/5", "0/5", "0/5"]
    for r in clon:
        for m in range(3):
            won, total = r[f"mode {m}"].split("/")
            assert 0 <= int(won) <= int(total)
    assert (tmp_path / "fig_4_22.png").stat().st_size > 0 and (tmp_path / "fig_4_24.png").stat().st_size > 0


def test_options_are_checked(tmp_path):
    from iocgym.benchmarks import mail_delivery

    with pytest.raises(ValueError, match="unknown mail-delivery option"):
        mail_delivery.run(BenchmarkConfig(out=tmp_path, quick=True, options={"trees": 3}))
    with pytest.raises(ValueError, match="part"):
        mail_delivery.run(BenchmarkConfig(out=tmp_path, quick=True, options={"part": "tables"}))
