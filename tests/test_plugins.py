"""Third-party agents through the ``iocgym.agents`` entry-point group, as docs/plugins.md shows.

The package is built from the code blocks of docs/plugins.md themselves, so the documented
example is checked as written. It is made importable with its entry point the way ``pip
install`` does it: a package folder plus a ``*.dist-info`` (METADATA, entry_points.txt) on
``PYTHONPATH``, in a subprocess so this test process's registry stays untouched.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"


def _block(text: str, caption: str, lang: str) -> str:
    m = re.search(re.escape(caption) + r"\s*```" + lang + r"\n(.*?)```", text, re.S)
    assert m, f"docs/plugins.md has no ```{lang} block after {caption!r}"
    return m.group(1)


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory) -> Path:
    text = DOC.read_text()
    root = tmp_path_factory.mktemp("site")
    (root / "my_iocgym_plugin").mkdir()
    (root / "my_iocgym_plugin" / "__init__.py").write_text(_block(text, "`my_iocgym_plugin/__init__.py`:", "python"))
    project = tomllib.loads(_block(text, "`pyproject.toml`:", "toml"))["project"]
    dist = root / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    lines = []
    for group, eps in project["entry-points"].items():
        lines.append(f"[{group}]")
        lines.extend(f"{name} = {target}" for name, target in eps.items())
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return root


def _iocgym(args: list[str], plugin_path: Path, timeout: float = 400) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(plugin_path), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "iocgym.cli", *args], capture_output=True, text=True,
                          env=env, timeout=timeout)


def test_entry_point_agent_is_listed(plugin_path):
    out = _iocgym(["agents", "--protocol", "CostToGoLearner"], plugin_path)
    assert out.returncode == 0, out.stderr
    line = next(l for l in out.stdout.splitlines() if l.startswith("kde-ctg"))
    assert "CostToGoLearner" in line and "(from my-iocgym-plugin)" in line
    # without the plug-in on the path it is not there
    plain = subprocess.run([sys.executable, "-m", "iocgym.cli", "agents"], capture_output=True, text=True)
    assert "kde-ctg" not in plain.stdout


def test_documented_agent_satisfies_its_protocol(plugin_path):
    sys.path.insert(0, str(plugin_path))
    try:
        import my_iocgym_plugin

        from iocgym.agents.protocols import CostToGoLearner

        rng = np.random.default_rng(0)
        X = rng.normal(size=(400, 2))
        agent = my_iocgym_plugin.KDECostToGo(bandwidth=0.5).fit((X, X))
        assert isinstance(agent, CostToGoLearner)
        # the brute-force KDE: -log mean_i exp(-|z - z_i|^2 / 2h^2) with z standardized
        Q = np.array([[0.0, 0.0], [2.0, -1.0], [4.0, 4.0]])
        Z = (Q[:, None] - agent.points_[None]) / agent.scale_
        expect = -np.log(np.mean(np.exp(-(Z**2).sum(-1) / (2 * 0.25)), axis=1))
        np.testing.assert_allclose(agent.cost_to_go(Q), expect, rtol=1e-10)
        assert np.argmin(agent.cost_to_go(Q)) == 0  # lowest cost-to-go where the demonstrations are
    finally:
        sys.path.remove(str(plugin_path))
        sys.modules.pop("my_iocgym_plugin", None)


def test_entry_point_agent_runs_in_the_pendulum_benchmark(plugin_path, tmp_path):
    out = _iocgym(["bench", "pendulum", "--quick", "--quiet", "--agents", "kde-ctg", "--out", str(tmp_path)],
                  plugin_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "kde-ctg" in out.stdout
    assert (tmp_path / "table.md").is_file() and "kde-ctg" in (tmp_path / "table.md").read_text()
