"""The ``iocgym`` command as a user runs it (a real subprocess)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

import iocgym
from iocgym.envs import ENV_SPECS


def _run(*args):
    return subprocess.run([sys.executable, "-m", "iocgym.cli", *args], capture_output=True, text=True, timeout=120)


def _closed_port() -> int:
    import socket

    with socket.socket() as sock:  # a port nothing listens on once the socket is closed
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_envs_lists_every_registered_id():
    out = _run("envs")
    assert out.returncode == 0
    for spec in ENV_SPECS:
        assert spec.id in out.stdout


def test_data_info_reports_the_shared_datasets(uji_v1_dir):
    out = _run("data", "info")
    assert out.returncode == 0, out.stderr
    assert "LASA handwriting: 30 shapes" in out.stdout
    assert "UJI Pen Characters v1: 1364 samples, 11 writers, 62 characters" in out.stdout


def test_user_mistakes_are_one_line_with_exit_2():
    for args, needle in [
        (("bench", "no-such-benchmark"), "unknown benchmark 'no-such-benchmark'"),
        (("agents", "--protocol", "Nope"), "unknown protocol 'Nope'; allowed:"),
        (("bench", "pendulum", "--jobs", "0"), "--jobs must be >= 1 or -1 (every core), got 0"),
        (("bench", "sb3", "--dry-run", "--set", "envs="), "sb3 option envs needs at least one name"),
        (("bench", "image-to-motion", "--dry-run", "--set", "symbols=,"), "option symbols needs at least one name"),
        (("bench", "image-to-motion", "--dry-run", "--set", "dataset=/nonexistent.npz"),
         "option dataset: no file '/nonexistent.npz'"),
        (("bench", "image-to-motion", "--dry-run", "--set", "chars=#"), "option chars must be UJI v1 labels"),
        (("bench", "mail-delivery", "--dry-run", "--part", "clustering", "--set", "person=bogus"),
         "option person must be one of"),
        (("bench", "mail-delivery", "--dry-run", "--set", "motor_noise=-1"), "mail-delivery option motor_noise"),
        (("bench", "sb3", "--dry-run", "--set", "timesteps=100", "--set", "scale=2"), "not both"),
        (("bench", "allegro-decoding", "--dry-run", "--set", "decode_pre_refresh=-5"),
         "decode_pre_refresh must be None, a positive integer period"),
        (("bench", "pendulum", "--dry-run", "--set", "agent.quick=true"), "agent.quick is not an agent keyword"),
        (("sweep", "pendulum", "--seeds", "0,-3"), "seeds must be non-negative integers, got [-3]"),
        (("bench", "pendulum", "--set", "discount=abc"), "pendulum option discount must be a finite number, got 'abc'"),
        (("bench", "mail-delivery-tables", "--set", "gif=maybe"), "option gif must be true or false, got 'maybe'"),
        (("sweep", "pendulum", "--seeds", "0,x"), "--seeds must be comma-separated integers, got 'x' in '0,x'"),
        (("bench", "--list-agents"), "--list-agents needs a benchmark NAME"),
        (("demo", "iocgym/KukaLetterWriting-v0", "--agent", "constant-high", "--out", "k.gif"),
         "agent 'constant-high' needs demonstrations or a reference from its benchmark"),
        (("demo", "iocgym/KukaLetterWriting-v0", "--agent", "ensemble-ioc", "--out", "k.gif"),
         "agent 'ensemble-ioc' is no Policy; --agent trains a reinforcement-learning agent on the env (sb3-ppo"),
        # agents a benchmark cannot run are refused before any work, as are empty or repeated lists
        (("bench", "handwriting-synthesis", "--agents", "gpirl"), "agent 'gpirl' is not a synthesizer"),
        (("bench", "sb3", "--agents", "impedance-learned"), "agent 'impedance-learned' is not an SB3Agent"),
        (("bench", "kuka-impedance", "--agents", "sb3-bc"), "agent 'sb3-bc' cannot be built for a letter"),
        (("bench", "env-speed", "--agents", "svr"), "env-speed takes no agents (it times every registered environment)"),
        (("bench", "pendulum", "--agents", ""), "--agents needs at least one agent name"),
        (("bench", "pendulum", "--agents", "svr,svr"), "--agents repeats svr: give each once"),
        (("bench", "pendulum", "--part", "foo"), "benchmark 'pendulum' has no parts"),
        (("sweep", "pendulum", "--agents", ""), "--agents needs at least one agent name"),
        (("bench", "handwriting-adaptation", "--agents", "adaptive"), "handwriting-adaptation takes no agents"),
        (("bench", "pendulum", "--quick", "--backend", "ray", "--address", f"127.0.0.1:{_closed_port()}"),
         "cannot reach the Ray cluster at 127.0.0.1:"),
    ]:
        out = _run(*args)
        assert out.returncode == 2
        assert out.stderr.strip().count("\n") == 0 and needle in out.stderr
        assert "Traceback" not in out.stderr
    out = _run("data", "download", "uji", "--version", "3")
    assert out.returncode == 2 and "invalid choice" in out.stderr
    for command in (("bench", "pendulum"), ("demo", "iocgym/InvertedPendulum-v0", "--out", "x.gif"),
                    ("data", "generate", "image-motion")):
        out = _run(*command, "--seed", "-1")  # argparse's own usage error, before any work
        assert out.returncode == 2 and "argument --seed: must be a non-negative integer, got '-1'" in out.stderr


def test_one_held_out_writer_is_refused_before_any_work(uji_v1_dir):
    out = _run("bench", "handwriting-synthesis", "--set", "n_test_writers=1")  # the writer-grouped folds need 2
    assert out.returncode == 2 and "n_test_writers must be in [2, 10], got 1" in out.stderr
    assert out.stderr.strip().count("\n") == 0


def test_a_closed_pipe_is_no_traceback():
    # `iocgym agents | head -1`: the reader is gone (closed here before the command has imported)
    proc = subprocess.Popen([sys.executable, "-m", "iocgym.cli", "agents"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 141 and b"Traceback" not in err, err


def test_an_out_path_that_is_a_file_is_refused(tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("keep me")
    for command in (("bench", "pendulum", "--quick"), ("sweep", "pendulum", "--quick")):
        out = _run(*command, "--out", str(target))
        assert out.returncode == 2 and f"--out {target} is an existing file" in out.stderr
    assert target.read_text() == "keep me"
    out = _run("bench", "pendulum", "--quick", "--out", str(target / "sub"))  # under a file: before any work
    assert out.returncode == 2 and f"{target} is a file, not a folder" in out.stderr and "Traceback" not in out.stderr
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    out = _run("bench", "pendulum", "--quick", "--out", str(tmp_path / "dangling"))
    assert out.returncode == 2 and "is a broken symbolic link" in out.stderr


def test_list_agents_shows_only_what_the_benchmark_runs():
    out = _run("bench", "handwriting-synthesis", "--list-agents")
    assert out.returncode == 0 and [line.split()[0] for line in out.stdout.splitlines()] == ["lognormal-handwriting"]
    out = _run("bench", "allegro-decoding", "--list-agents")
    assert out.returncode == 0 and out.stdout.startswith("allegro-decoding takes no agents")
    names = {line.split()[0] for line in _run("bench", "sb3", "--list-agents").stdout.splitlines()}
    assert {"sb3-ppo", "sb3-sac", "sb3-td3"} <= names and not names & {"sb3-bc", "impedance-learned"}


def test_version_and_help():
    assert iocgym.__version__
    out = _run("--help")
    assert out.returncode == 0 and "bench" in out.stdout


def test_more_mistakes_are_one_line_errors_before_any_work(tmp_path, capsys):
    """Run in-process (the same ``main`` as the console script) to keep the test quick."""
    import json

    from iocgym.cli import main

    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    listed = tmp_path / "list.json"
    listed.write_text(json.dumps([1]))
    folder = tmp_path / "a.gif"
    folder.mkdir()
    for args, needle in [
        (("demo", "iocgym/InvertedPendulum-v0", "--steps", "3", "--out", str(blocker / "d.gif")), "is a file, not a folder"),
        (("demo", "iocgym/InvertedPendulum-v0", "--steps", "3", "--out", str(folder)), "is a folder; give a file name"),
        (("data", "generate", "image-motion", "--n-per-char", "1", "--chars", "a", "--out", str(blocker / "x.npz")),
         "is a file, not a folder"),
        (("serve", "--db", str(tmp_path)), "is a folder; give the SQLite file"),
        (("serve", "--db", str(tmp_path / "s.sqlite"), "--study-config", str(listed)),
         "study_config must be a StudyConfig or a dict of its fields"),
        (("serve", "--db", str(tmp_path / "s.sqlite"), "--study-config", str(tmp_path)), "--study-config"),
        (("bench", "pendulum", "--set", "discount=100000000000000000000"), "discount"),
        (("bench", "mail-delivery-tables", "--quick", "--set", "person=[]"), "person must be one of"),
        (("bench", "kuka-impedance", "--quick", "--set", "letters="), "letters needs at least one name (a comma list, e.g. G,N,W)"),
        (("bench", "env-speed", "--quick", "--set", "envs="), "envs needs at least one name"),
        (("bench", "handwriting-synthesis", "--quick", "--set", "labels=,"), "labels needs at least one name (a comma list, e.g. a,b,c)"),
        (("bench", "handwriting-adaptation", "--quick", "--set", "evidence=abc"), "evidence must be 'density' or 'quadratic'"),
    ]:
        assert main(list(args)) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, (args, err)
    assert blocker.read_text() == "keep me" and not list(tmp_path.glob("*.sqlite"))


def test_dry_run_and_describe():
    """--dry-run checks as a run would and writes nothing; --describe prints the docs and the options."""
    out = _run("bench", "pendulum", "--dry-run", "--set", "n_fit=3", "--out", "/nonexistent-parent/x")
    assert out.returncode == 0 and "are valid (dry run: nothing was run or written)" in out.stdout
    assert not Path("/nonexistent-parent").exists()
    out = _run("bench", "pendulum", "--describe")
    assert out.returncode == 0 and "inverted pendulum experiment" in out.stdout
    assert re.search(r"^  ensemble_sizes +\[5, 10, 20, 30, 50, 75\] / \[5, 50\]$", out.stdout, re.M)
    for args in (("allegro-decoding", "--set", "decode_pre_refresh=0"), ("sb3", "--set", "scale_envs=null")):
        out = _run("bench", *args, "--dry-run")  # 0 = never refresh, null = no per-env scales, as before
        assert out.returncode == 0, out.stderr
    out = _run("bench", "sb3", "--describe")
    assert "--set options: envs, eval_points, floors, n_eval, resume, scale, scale_envs, threads, timesteps" in out.stdout


def test_image_to_motion_takes_a_dataset_named_without_its_npz_suffix(tmp_path):
    """`iocgym data generate image-motion --out pairs` writes pairs.npz, which `dataset=pairs` names
    (ImageMotionPairs.load adds the suffix); the new existence check had refused it."""
    (tmp_path / "pairs.npz").write_bytes(b"")
    out = _run("bench", "image-to-motion", "--quick", "--dry-run", "--set", f"dataset={tmp_path / 'pairs'}")
    assert out.returncode == 0, out.stderr
    out = _run("bench", "image-to-motion", "--quick", "--dry-run", "--set", f"dataset={tmp_path / 'nope'}")
    assert out.returncode == 2 and "option dataset: no file" in out.stderr


def _uji_v1_available() -> bool:
    from iocgym.datasets import load_uji

    try:
        load_uji(1, labels=["a"])
    except (OSError, ValueError):
        return False
    return True


@pytest.mark.skipif(not _uji_v1_available(), reason="UJI v1 not in the data home (IOCGYM_DATA)")
def test_handwriting_synthesis_agent_options_are_checked_in_the_dry_run():
    """Values from --set agent.KEY had been TypeErrors after the SNR stage of a real run."""
    for args, needle in [(("--set", "agent.n_points=abc"), "n_points must be an integer >= 3, got 'abc'"),
                         (("--set", "agent.random_state=abc"), "random_state must be None, an integer >= 0")]:
        out = _run("bench", "handwriting-synthesis", "--dry-run", *args)
        assert out.returncode == 2 and out.stderr.strip().count("\n") == 0 and needle in out.stderr, out.stderr
