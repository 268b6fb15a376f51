"""Quick runs of the kuka-impedance and env-speed benchmarks (the CI sizes)."""

import numpy as np

from iocgym.benchmarks.common import BenchmarkConfig


def test_kuka_impedance_quick(tmp_path):
    from iocgym.benchmarks import get_benchmark

    mod = get_benchmark("kuka-impedance")
    res = mod.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False,
                                  options={"learner": "gaussian", "render": "false"}))
    rows = {(r["policy"], r["push"]): r for r in res.rows}
    assert len(res.rows) == 9  # 3 policies x (no push, agree-radial, vary-radial)
    # learned stiffness: stiffer than low where demos agree, more compliant than high where they vary
    assert rows[("impedance-learned", "agree-radial")]["peak dev (mm)"] < rows[("constant-low", "agree-radial")]["peak dev (mm)"]
    assert rows[("impedance-learned", "vary-radial")]["peak dev (mm)"] > rows[("constant-high", "vary-radial")]["peak dev (mm)"]
    assert rows[("constant-high", "none")]["rmse (mm)"] < rows[("constant-low", "none")]["rmse (mm)"]
    assert (tmp_path / "table.md").exists() and (tmp_path / "table.csv").exists()
    assert all(np.isfinite(r["contact"]) for r in res.rows)


def test_env_speed_quick(tmp_path):
    from iocgym.benchmarks import get_benchmark

    mod = get_benchmark("env-speed")
    res = mod.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False,
                                  options={"steps": 50, "repeats": 1, "envs": "iocgym/KukaLetterWriting-v0"}))
    (row,) = res.rows
    assert row["frame_skip"] == 5 and row["steps/s"] > 0 and row["ratio"] > 0
