"""UJI parsers on hand-written files (coverage audit; no data set needed): a small valid v1 file
parses to the hand-checked characters, and every kind of corrupt v1 / v2 file is a ValueError that
names the file and the line. Episodes keep task frames through both layouts."""

from __future__ import annotations

import numpy as np
import pytest

from iocgym.datasets import Trajectories
from iocgym.datasets.episodes import from_episodes, to_episodes
from iocgym.datasets.uji import parse_v1, parse_v2

V1 = """.LEXICON "a" "b"
.COMMENT a hand-made writer file: two labels, two sessions
.SEGMENT CHARACTER 0 ? "a"
.PEN_DOWN
1 2
3 4
.PEN_UP
.SEGMENT CHARACTER 1-2 ? "b"
.PEN_DOWN
5 6
.PEN_UP
.PEN_DOWN
7 8
9 10
.PEN_UP
.SEGMENT CHARACTER 3 ? "a"
.PEN_DOWN
0 0
.PEN_UP
.SEGMENT CHARACTER 4 ? "b"
.PEN_DOWN
-1 5
.PEN_UP
""".splitlines()


def _write(tmp_path, lines, name="UJIpenchars-w42"):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="ascii")
    return path


def test_a_hand_made_v1_file_parses_to_its_characters(tmp_path):
    chars = parse_v1(_write(tmp_path, V1))
    assert [(c.label, c.writer, c.session, c.split) for c in chars] == [
        ("a", "w42", 1, ""), ("b", "w42", 1, ""), ("a", "w42", 2, ""), ("b", "w42", 2, "")]
    expected = [[[[1, -2], [3, -4]]], [[[5, -6]], [[7, -8], [9, -10]]], [[[0, 0]]], [[[-1, -5]]]]  # y flipped up
    for c, strokes in zip(chars, expected):
        assert len(c.strokes) == len(strokes)
        for got, want in zip(c.strokes, strokes):
            np.testing.assert_array_equal(got, np.array(want, dtype=float))


def _replace(lines, index, new):
    out = list(lines)
    out[index:index + 1] = new
    return out


def _line(text):
    return V1.index(text)  # 0-based index; the parser reports 1-based lines


SEG_A2, SEG_B1, SEG_B2 = '.SEGMENT CHARACTER 3 ? "a"', '.SEGMENT CHARACTER 1-2 ? "b"', '.SEGMENT CHARACTER 4 ? "b"'


@pytest.mark.parametrize("make, message", [
    (lambda: _replace(V1, _line(SEG_A2), ['.SEGMENT CHARACTER x ? "a"']),
     rf"line {_line(SEG_A2) + 1}: malformed \.SEGMENT line"),
    (lambda: _replace(V1, _line("5 6"), ["5 6", ".PEN_DOWN"]), rf"line {_line('5 6') + 2}: \.PEN_DOWN inside an open stroke"),
    (lambda: _replace(V1, _line("5 6"), ["5 6", ".PEN_UP"]), rf"line {_line('5 6') + 3}: \.PEN_UP without \.PEN_DOWN"),
    (lambda: _replace(V1, _line("0 0"), []), rf"line {_line('0 0') + 1}: empty stroke"),
    (lambda: V1 + ['.LEXICON "a"'], rf"line {len(V1) + 1}: a second \.LEXICON line"),
    (lambda: _replace(V1, 0, [".LEXICON a b"]), r"line 1: \.LEXICON line without any quoted label"),
    (lambda: _replace(V1, _line("1 2"), ["1 2 3"]), rf"line {_line('1 2') + 1}: expected a point 'x y' inside a stroke"),
    (lambda: V1 + ["3 3"], rf"line {len(V1) + 1}: expected a point 'x y' inside a stroke, got '3 3'"),
    (lambda: _replace(V1, _line(SEG_B1), ['.SEGMENT CHARACTER 2-3 ? "b"']),
     rf"line {_line(SEG_B1) + 1}: segment claims strokes 2-3, expected to start at 1"),
    (lambda: _replace(V1, _line(SEG_B2), ['.SEGMENT CHARACTER 4-5 ? "b"']),
     r"segment claims stroke 5 but the file has 5 \(truncated\?\)"),
    (lambda: V1 + [".PEN_DOWN", "1 1", ".PEN_UP"], r": 1 stroke\(s\) after the last segment belong to no character"),
])
def test_each_kind_of_corrupt_v1_file_names_file_and_line(tmp_path, make, message):
    with pytest.raises(ValueError, match="UJIpenchars-w42.*" + message):
        parse_v1(_write(tmp_path, make()))


def test_a_non_ascii_v1_file_is_a_value_error(tmp_path):
    path = tmp_path / "UJIpenchars-w42"
    path.write_bytes("\n".join(V1).encode("ascii").replace(b"1 2", b"1 \xff2"))
    with pytest.raises(ValueError, match=r"UJIpenchars-w42: not an ASCII UJI v1 file"):
        parse_v1(path)


V2 = ["// comment", "WORD \u00f1 trn_UJI_W07-02", "NUMSTROKES 2", "POINTS 2 # 1 2 3 4", "POINTS 1 # 5 6"]


def test_v2_reads_latin_1_labels(tmp_path):
    path = tmp_path / "ujipenchars2.txt"
    path.write_bytes("\n".join(V2).encode("latin-1"))  # not UTF-8: the documented fallback
    (c,) = parse_v2(path)
    assert (c.label, c.writer, c.session, c.split) == ("\u00f1", "UJI_W07", 2, "trn")
    np.testing.assert_array_equal(c.strokes[0], [[1, -2], [3, -4]])
    np.testing.assert_array_equal(c.strokes[1], [[5, -6]])


@pytest.mark.parametrize("index, line, message", [
    (1, "WORD a trn_XYZ_W07-02", r"line 2: expected 'WORD <char> <trn\|tst>_<UJI\|UPV>_W<NN>-<session>'"),
    (2, "STROKES 2", r"line 3: expected NUMSTROKES after WORD"),
    (2, "NUMSTROKES two", r"line 3: malformed NUMSTROKES line"),
    (3, "POINTS 2 1 2 3 4", r"line 4: expected 'POINTS k # x1 y1 \.\.\.'"),
    (3, "POINTS 2 # 1 2 3 4.5", r"line 4: non-integer value in POINTS line"),
])
def test_each_kind_of_corrupt_v2_file_names_the_line(tmp_path, index, line, message):
    path = tmp_path / "ujipenchars2.txt"
    path.write_text("\n".join(_replace(V2, index, [line])), encoding="utf-8")
    with pytest.raises(ValueError, match="ujipenchars2.txt, " + message):
        parse_v2(path)


@pytest.mark.parametrize("layout", ["minari", "imitation"])
def test_task_frames_and_a_non_uniform_phase_survive_both_layouts(layout):
    rng = np.random.default_rng(0)
    frames = np.tile(np.eye(4), (3, 2, 1, 1))
    frames[:, :, :3, 3] = rng.normal(size=(3, 2, 3))
    t = Trajectories(states=rng.normal(size=(3, 5, 2)), frames=frames, phase=[0.0, 0.1, 0.5, 0.6, 1.0])
    back, extra = from_episodes(to_episodes(t, layout))
    np.testing.assert_array_equal(back.frames, t.frames)
    np.testing.assert_array_equal(back.phase, t.phase)
    np.testing.assert_array_equal(back.states, t.states)
    assert back.actions is None and extra["terminal"].all()
    # resampled to another horizon: the per-demonstration frames are kept (documented), the states
    # follow their own normalized time
    back, _ = from_episodes(to_episodes(t, layout), horizon=9)
    np.testing.assert_array_equal(back.frames, t.frames)
    np.testing.assert_allclose(back.states[:, ::2], t.states, atol=1e-12)
    np.testing.assert_allclose(back.states[:, 1], 0.5 * (t.states[:, 0] + t.states[:, 1]), atol=1e-12)


def test_one_dimensional_observations_become_one_state_column():
    eps = [{"obs": np.arange(4.0), "acts": np.ones(3), "infos": None, "terminal": False},
           {"obs": 2 * np.arange(4.0), "acts": np.zeros(3), "infos": None, "terminal": True}]
    traj, extra = from_episodes(eps)
    np.testing.assert_array_equal(traj.states[..., 0], [[0, 1, 2, 3], [0, 2, 4, 6]])
    np.testing.assert_array_equal(traj.actions[..., 0], [[1, 1, 1], [0, 0, 0]])
    np.testing.assert_array_equal(extra["terminal"], [False, True])
    assert "rewards" not in extra
