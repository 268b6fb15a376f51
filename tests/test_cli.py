"""The ``iocgym`` command as a user runs it (a real subprocess)."""

import subprocess
import sys

import iocgym
from iocgym.envs import ENV_SPECS


def _run(*args):
    return subprocess.run([sys.executable, "-m", "iocgym.cli", *args], capture_output=True, text=True, timeout=120)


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
        (("bench", "pendulum", "--jobs", "0"), "n_jobs must be a positive integer or -1"),
        (("sweep", "pendulum", "--seeds", "0,-3"), "seeds must be non-negative integers, got [-3]"),
        (("bench", "pendulum", "--set", "discount=abc"), "pendulum option discount must be a finite number, got 'abc'"),
        (("bench", "mail-delivery-tables", "--set", "gif=maybe"), "option gif must be true or false, got 'maybe'"),
        (("sweep", "pendulum", "--seeds", "0,x"), "--seeds must be comma-separated integers, got 'x' in '0,x'"),
        (("bench", "--list-agents"), "--list-agents needs a benchmark NAME"),
        (("demo", "iocgym/KukaLetterWriting-v0", "--agent", "constant-high", "--out", "k.gif"),
         "agent 'constant-high' needs demonstrations or a reference from its benchmark"),
        (("demo", "iocgym/KukaLetterWriting-v0", "--agent", "ensemble-ioc", "--out", "k.gif"),
         "agent 'ensemble-ioc' is no Policy; --agent trains a reinforcement-learning agent on the env (sb3-ppo"),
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


def test_version_and_help():
    assert iocgym.__version__
    out = _run("--help")
    assert out.returncode == 0 and "bench" in out.stdout
