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


def test_the_documented_script_registers_and_runs_an_agent(plugin_path, tmp_path):
    """docs/plugins.md's script example (register, BenchmarkConfig, run) as written."""
    script = _block(DOC.read_text(), "registered once more under another name with another bandwidth):", "python")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(plugin_path), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=400)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.rstrip().endswith("[]")  # result.failed: nothing failed
    table = (tmp_path / "results" / "my-pendulum" / "table.md").read_text()
    assert "| kde-narrow |" in table and "| ensemble-ioc |" in table


# ---------------------------------------------------------------------------- bad input, in-process
@pytest.fixture
def clean_registry():
    """Restore the registry (and its entry-point bookkeeping) after a test that changes it."""
    from iocgym.agents import registry

    registry._load_entry_points()
    saved = (dict(registry._REGISTRY), dict(registry._plugin_added), dict(registry._plugin_errors),
             registry._entry_points_loaded)
    yield registry
    registry._REGISTRY.clear()
    registry._REGISTRY.update(saved[0])
    registry._plugin_added.clear()
    registry._plugin_added.update(saved[1])
    registry._plugin_errors.clear()
    registry._plugin_errors.update(saved[2])
    registry._entry_points_loaded = saved[3]


class _Echo:
    def __init__(self, gain=1.0):
        self.gain = gain

    def act(self, obs):
        return self.gain * np.asarray(obs)


def test_register_rejects_bad_names_factories_protocols_and_options(clean_registry):
    from iocgym.agents import register

    for name in ("", "my agent", "a,b", None, 3):
        with pytest.raises(ValueError, match="agent name"):
            register(name, _Echo)
    with pytest.raises(ValueError, match="already registered.*overwrite=True"):
        register("sb3-ppo", _Echo)
    with pytest.raises(ValueError, match="factory must be"):
        register("t-noncallable", 42)
    with pytest.raises(ValueError, match="'module:attr'"):
        register("t-nocolon", "no_colon")
    with pytest.raises(ValueError, match=r"protocols must be a tuple or list.*'Policy'"):
        register("t-strproto", _Echo, protocols="Policy")
    with pytest.raises(ValueError, match=r"unknown protocol\(s\) \['Nope'\]; allowed"):
        register("t-unknown", _Echo, protocols=("Nope",))
    with pytest.raises(ValueError, match="defaults must be a dict"):
        register("t-defaults", _Echo, defaults=[1, 2])
    with pytest.raises(ValueError, match="description must be a string"):
        register("t-desc", _Echo, description=5)
    assert not [n for n in clean_registry._REGISTRY if n.startswith("t-")]  # nothing half-registered
    # valid registrations are unchanged
    register("t-ok", _Echo, protocols=["Policy"], defaults={"gain": 2.0})
    assert clean_registry.make("t-ok").gain == 2.0


def test_the_source_of_an_agent_defaults_to_its_factorys_package(clean_registry, capsys):
    """A script's agent had been listed and named in errors as registered by iocgym."""
    from iocgym.agents import agent_specs, register
    from iocgym.cli import main

    assert {s.source for s in agent_specs()} == {"iocgym"}  # the built-ins (no plug-in installed here)
    assert register("t-here", _Echo).source == _Echo.__module__.split(".")[0] != "iocgym"
    assert register("t-str", "my_pkg.agents:MyIOC").source == "my_pkg"
    script = type("ScriptAgent", (), {"__module__": "__main__"})
    assert register("t-script", script, description="from a script").source == "__main__"
    assert register("t-named", script, source="my-dist").source == "my-dist"
    from functools import partial

    assert register("t-partial", partial(_Echo, gain=2.0)).source == _Echo.__module__.split(".")[0]
    assert main(["agents"]) == 0
    listed = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert listed["t-script"].endswith("from a script (from __main__)")
    assert "(from" not in listed["sb3-ppo"]


def test_make_reports_unknown_names_bad_kwargs_and_unimportable_factories(clean_registry):
    from iocgym.agents import AgentImportError, get_spec, make, register

    with pytest.raises(ValueError, match=r"unknown agent 'nope'; registered: .*sb3-ppo"):
        make("nope")
    with pytest.raises(ValueError, match="unknown agent"):
        get_spec(["not", "hashable"])
    register("t-echo", _Echo)
    with pytest.raises(ValueError, match=r"cannot make agent 't-echo': .*'bogus'; its parameters: gain"):
        make("t-echo", bogus=1)
    register("t-nomod", "no_such_module_xyz:Agent")
    with pytest.raises(AgentImportError, match="t-nomod.*no_such_module_xyz") as info:
        make("t-nomod")
    assert isinstance(info.value, ImportError) and isinstance(info.value, ValueError)
    register("t-noattr", "iocgym.agents.baselines.bc:NoSuchAgent")
    with pytest.raises(ValueError, match="has no attribute 'NoSuchAgent'"):
        make("t-noattr")


def _fake_plugin_module(monkeypatch):
    import types

    from importlib import metadata

    mod = types.ModuleType("fake_iocgym_plugin")

    def good():
        from iocgym.agents import register

        register("t-plugged", _Echo, protocols=("Policy",), source="fake-plugin")
        register("t-plugged-default", _Echo, protocols=("Policy",))  # no source: the plug-in's

    own = type("Echo", (_Echo,), {"__module__": "fake_iocgym_plugin"})  # a class of the plug-in's own package

    def broken():
        from iocgym.agents import register

        register("t-half", own, protocols=("Policy",))  # registered, then the hook fails
        register("sb3-ppo", own, protocols=("Policy",), overwrite=True)
        register("t-other", _Echo, protocols=("Policy",))  # another package's agent (e.g. a module it imported)
        raise RuntimeError("plug-in bug")

    mod.good, mod.broken = good, broken
    monkeypatch.setitem(sys.modules, "fake_iocgym_plugin", mod)
    group = "iocgym.agents"
    eps = [metadata.EntryPoint("missing", "no_such_module_xyz:register_agents", group),
           metadata.EntryPoint("broken", "fake_iocgym_plugin:broken", group),
           metadata.EntryPoint("good", "fake_iocgym_plugin:good", group)]
    return lambda group=None, **_: [ep for ep in eps if ep.group == group]


def test_a_broken_plugin_is_skipped_and_reported_and_reloading_works(clean_registry, monkeypatch):
    from iocgym.agents import PluginLoadWarning, get_spec, load_entry_points, plugin_errors

    monkeypatch.setattr(clean_registry.metadata, "entry_points", _fake_plugin_module(monkeypatch))
    with pytest.warns(PluginLoadWarning) as record:
        load_entry_points(force=True)
    messages = " ".join(str(w.message) for w in record)
    assert "no_such_module_xyz" in messages and "plug-in bug" in messages
    assert get_spec("t-plugged").source == "fake-plugin"  # the good plug-in still registered
    assert get_spec("t-plugged-default").source == "good"  # the entry point's name (this fake has no distribution)
    assert get_spec("sb3-ppo").source == "iocgym"  # what the failed plug-in overwrote is restored
    with pytest.raises(ValueError, match="unknown agent 't-half'"):
        get_spec("t-half")  # and what it registered before failing is gone: it loads whole or not at all
    assert get_spec("t-other").factory is _Echo  # what another package registered meanwhile stays
    assert "with every agent it had registered before the error" in messages
    from iocgym.agents import register

    assert register("t-after", _Echo).source == _Echo.__module__.split(".")[0]  # outside a hook: the factory's package
    errors = plugin_errors()
    assert set(errors) == {"missing = no_such_module_xyz:register_agents", "broken = fake_iocgym_plugin:broken"}
    with pytest.raises(ValueError, match="plug-ins that failed to load: .*broken"):
        get_spec("nope")
    # a forced reload re-runs the hooks: no 'already registered' from the good plug-in
    with pytest.warns(PluginLoadWarning):
        load_entry_points(force=True)
    assert get_spec("t-plugged").source == "fake-plugin" and len(plugin_errors()) == 2


def test_iocgym_agents_survives_a_broken_installed_plugin(plugin_path, tmp_path):
    dist = tmp_path / "broken_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[iocgym.agents]\nbroken = no_such_module_xyz:register_agents\n")
    out = _iocgym(["agents"], Path(os.pathsep.join([str(tmp_path), str(plugin_path)])))
    assert out.returncode == 0, out.stderr
    assert any(l.startswith("kde-ctg") for l in out.stdout.splitlines())  # the working plug-in is listed
    assert any(l.startswith("sb3-ppo") for l in out.stdout.splitlines())
    assert "broken = no_such_module_xyz:register_agents (from broken-plugin)" in out.stderr
    assert "Traceback" not in out.stderr
