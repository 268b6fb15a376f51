from collections import Counter

import numpy as np
import pytest

from iocgym.datasets import load_uji
from iocgym.datasets.uji import parse_v1, parse_v2


def test_v1_counts_match_the_published_description(uji_v1_dir):
    chars = load_uji(1, root=uji_v1_dir)
    assert len(chars) == 1364
    assert len({c.writer for c in chars}) == 11
    counts = Counter(c.label for c in chars)
    assert len(counts) == 62 and set(counts.values()) == {22}
    assert sum(c.n_strokes for c in chars) == 1854
    assert sum(len(c.points) for c in chars) == 74592
    assert Counter(c.session for c in chars) == {1: 682, 2: 682}
    per_writer = Counter()
    for c in chars:
        per_writer[c.writer] += c.n_strokes
    assert per_writer["w01"] == 146 and per_writer["w07"] == 188


def test_v1_y_points_up(uji_v1_dir):
    # A descender ("g", "p", "y") reaches further below the character's body than its top rises
    # above it: with y up, the lowest point lies farther from the mean than the highest (65 of
    # the 66 samples; with y pointing down, 1 of 66). The check had passed either way.
    chars = load_uji(1, root=uji_v1_dir, labels=["g", "p", "y"])
    below = np.array([c.points[:, 1].mean() - c.points[:, 1].min() for c in chars])
    above = np.array([c.points[:, 1].max() - c.points[:, 1].mean() for c in chars])
    assert len(chars) == 66 and np.mean(below > above) > 0.95


def _write_v2(chars, path):
    lines = ["// UJI Pen Characters v2 fixture written by the test", "// ASCII char: mixed"]
    for c in chars:
        lines.append(f"WORD {c.label} trn_UJI_W{int(c.writer[1:]):02d}-{c.session:02d}")
        lines.append(f"  NUMSTROKES {c.n_strokes}")
        for s in c.strokes:
            flat = " ".join(f"{int(x)} {int(-y)}" for x, y in s)  # back to y down
            lines.append(f"  POINTS {len(s)} # {flat}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def test_v2_fixture_parses_to_the_same_points(uji_v1_dir, tmp_path):
    v1 = load_uji(1, root=uji_v1_dir, writers=["w01", "w02"])
    _write_v2(v1, tmp_path / "ujipenchars2.txt")
    v2 = load_uji(2, root=tmp_path)
    assert len(v2) == len(v1) == 248
    for a, b in zip(v1, v2):
        assert (a.label, a.session, b.writer, b.split) == (b.label, b.session, f"UJI_W{a.writer[1:]}", "trn")
        assert a.n_strokes == b.n_strokes
        for sa, sb in zip(a.strokes, b.strokes):
            np.testing.assert_array_equal(sa, sb)


def test_corrupt_v1_line_names_file_and_line(uji_v1_dir, tmp_path):
    lines = (uji_v1_dir / "UJIpenchars-w01").read_text().splitlines()
    idx = next(i for i, l in enumerate(lines) if l.strip() and l[0] == " ")
    lines[idx] = " 557 abc"
    bad = tmp_path / "UJIpenchars-w01"
    bad.write_text("\n".join(lines))
    with pytest.raises(ValueError, match=rf"UJIpenchars-w01, line {idx + 1}: non-integer"):
        parse_v1(bad)


def test_truncated_v1_file_is_reported(uji_v1_dir, tmp_path):
    text = (uji_v1_dir / "UJIpenchars-w03").read_text()
    cut = tmp_path / "UJIpenchars-w03"
    cut.write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match="UJIpenchars-w03.*(truncated|ends inside)"):
        parse_v1(cut)


def test_truncated_v2_file_is_reported(tmp_path):
    path = tmp_path / "ujipenchars2.txt"
    path.write_text("WORD a trn_UJI_W01-01\n  NUMSTROKES 2\n  POINTS 2 # 1 2 3 4\n")
    with pytest.raises(ValueError, match="ujipenchars2.txt, line .*truncated"):
        parse_v2(path)
    path.write_text("WORD a trn_UJI_W01-01\n  NUMSTROKES 1\n  POINTS 3 # 1 2 3 4\n")
    with pytest.raises(ValueError, match="announces 3 points but has 4"):
        parse_v2(path)
    for count in ("0", "-1"):
        path.write_text(f"WORD a trn_UJI_W01-01\n  NUMSTROKES {count}\n")
        with pytest.raises(ValueError, match=f"ujipenchars2.txt, line 2: NUMSTROKES must be >= 1"):
            parse_v2(path)


def test_unknown_letter_and_writer_list_what_exists(uji_v1_dir):
    with pytest.raises(ValueError, match=r"unknown UJI v1 character\(s\) \['\?'\]; available: 0 1 2"):
        load_uji(1, root=uji_v1_dir, labels=["?"])
    with pytest.raises(ValueError, match="available: w01, w02"):
        load_uji(1, root=uji_v1_dir, writers=["w99"])


def test_missing_files_say_how_to_get_them(tmp_path):
    with pytest.raises(FileNotFoundError, match="iocgym data download uji --version 1"):
        load_uji(1, root=tmp_path)


def _v1_lines(uji_v1_dir):
    return (uji_v1_dir / "UJIpenchars-w01").read_text().splitlines()


def test_v1_file_cut_at_a_segment_boundary_is_reported(uji_v1_dir, tmp_path):
    lines = _v1_lines(uji_v1_dir)
    seg = [i for i, l in enumerate(lines) if l.startswith(".SEGMENT")]
    cut = tmp_path / "UJIpenchars-w01"
    cut.write_text("\n".join(lines[: seg[100]]) + "\n")  # 100 whole characters, then nothing
    with pytest.raises(ValueError, match=r"UJIpenchars-w01: 100 segments, but its \.LEXICON of 62 labels implies 124"):
        parse_v1(cut)


@pytest.mark.parametrize("keep", ["nothing", "header"])
def test_empty_or_header_only_v1_file_is_reported(uji_v1_dir, tmp_path, keep):
    lines = _v1_lines(uji_v1_dir)
    first = next(i for i, l in enumerate(lines) if l.startswith(".SEGMENT"))
    bad = tmp_path / "UJIpenchars-w01"
    bad.write_text("" if keep == "nothing" else "\n".join(lines[:first]) + "\n")
    with pytest.raises(ValueError, match="UJIpenchars-w01: no .SEGMENT line"):
        parse_v1(bad)


def test_v1_file_with_a_broken_folder_copy_does_not_lose_a_writer(uji_v1_dir, tmp_path):
    import shutil

    for name in sorted(p.name for p in uji_v1_dir.glob("UJIpenchars-w*")):
        shutil.copyfile(uji_v1_dir / name, tmp_path / name)
    (tmp_path / "UJIpenchars-w05").write_text("")
    with pytest.raises(ValueError, match="UJIpenchars-w05"):
        load_uji(1, root=tmp_path)


def test_v1_segment_order_and_lexicon_are_checked(uji_v1_dir, tmp_path):
    lines = _v1_lines(uji_v1_dir)
    bad = tmp_path / "UJIpenchars-w01"
    bad.write_text("\n".join(l for l in lines if not l.startswith(".LEXICON")))
    with pytest.raises(ValueError, match="UJIpenchars-w01: no .LEXICON line"):
        parse_v1(bad)
    seg = [i for i, l in enumerate(lines) if l.startswith(".SEGMENT")]
    relabelled = list(lines)
    relabelled[seg[3]] = relabelled[seg[3]].replace('"d"', '"x"')
    bad.write_text("\n".join(relabelled))
    with pytest.raises(ValueError, match=rf"UJIpenchars-w01, line {seg[3] + 1}: segment 3 is labelled 'x'"):
        parse_v1(bad)


def test_intact_v1_file_parses_two_sessions_in_lexicon_order(uji_v1_dir):
    chars = parse_v1(uji_v1_dir / "UJIpenchars-w01")
    assert len(chars) == 124
    assert [c.session for c in chars] == [1] * 62 + [2] * 62
    assert [c.label for c in chars[:62]] == [c.label for c in chars[62:]]


@pytest.mark.parametrize("kwargs", [{"writers": "w01"}, {"labels": "ab"}])
def test_one_string_for_writers_or_labels_is_refused(uji_v1_dir, kwargs):
    with pytest.raises(ValueError, match="must be a list of names"):
        load_uji(1, root=uji_v1_dir, **kwargs)


@pytest.mark.parametrize("version", [1.0, True])
def test_version_must_be_an_integer(uji_v1_dir, version):
    with pytest.raises(ValueError, match="UJI version must be the integer 1 or 2"):
        load_uji(version, root=uji_v1_dir)


def test_numpy_integer_versions_are_accepted(uji_v1_dir):
    assert len(load_uji(np.int64(1), root=uji_v1_dir)) == 1364


# ------------------------------------------------------------------ independent truth: the files by hand


def _hand_parse_v1(text):
    """A deliberately different reading of a v1 file: split at '.SEGMENT', then at '.PEN_DOWN'/'.PEN_UP',
    keeping the raw 'x y' integers (y down, as stored)."""
    out = []
    for chunk in text.split(".SEGMENT CHARACTER ")[1:]:
        label = chunk.split('"')[1]
        strokes = []
        for piece in chunk.split(".PEN_DOWN")[1:]:
            body = piece.split(".PEN_UP")[0]
            strokes.append([tuple(int(v) for v in line.split()) for line in body.splitlines() if line.strip()])
        out.append((label, strokes))
    return out


def test_v1_points_equal_a_hand_parse_with_x_right_and_y_flipped_up(uji_v1_dir):
    # literal values read off UJIpenchars-w01: the first "a" starts at ' 557  844', the "j" (segment 9-10)
    # has two strokes, its first starting at ' 447  974'
    a = parse_v1(uji_v1_dir / "UJIpenchars-w01")
    np.testing.assert_array_equal(a[0].strokes[0][:3], [[557, -844], [550, -803], [550, -803]])
    assert a[9].label == "j" and a[9].n_strokes == 2
    np.testing.assert_array_equal(a[9].strokes[0][0], [447, -974])
    for name in ("UJIpenchars-w01", "UJIpenchars-w07"):
        chars = parse_v1(uji_v1_dir / name)
        hand = _hand_parse_v1((uji_v1_dir / name).read_text())
        assert len(chars) == len(hand) == 124
        for c, (label, strokes) in zip(chars, hand):
            assert c.label == label and c.writer == name[-3:] and c.n_strokes == len(strokes)
            for got, raw in zip(c.strokes, strokes):
                raw = np.array(raw, dtype=float)
                np.testing.assert_array_equal(got[:, 0], raw[:, 0])  # x as stored
                np.testing.assert_array_equal(got[:, 1], -raw[:, 1])  # y flipped to point up


def test_v2_literal_file_parses_field_by_field(tmp_path):
    # a hand-written v2 file (the grammar of the README), with a Latin-1 label and a UPV test writer
    text = ("// ASCII char: a\n"
            "WORD a trn_UJI_W01-01\n"
            "  NUMSTROKES 2\n"
            "  POINTS 3 # 1 2 3 4 5 6\n"
            "  POINTS 1 # 7 8\n"
            "// Non-ASCII char: ntilde\n"
            "WORD \xf1 tst_UPV_W33-02\n"
            "  NUMSTROKES 1\n"
            "  POINTS 2 # -1 0 10 20\n")
    path = tmp_path / "ujipenchars2.txt"
    path.write_bytes(text.encode("latin-1"))
    a, n = parse_v2(path)
    assert (a.label, a.writer, a.session, a.split, a.n_strokes) == ("a", "UJI_W01", 1, "trn", 2)
    np.testing.assert_array_equal(a.strokes[0], [[1, -2], [3, -4], [5, -6]])
    np.testing.assert_array_equal(a.strokes[1], [[7, -8]])
    assert (n.label, n.writer, n.session, n.split, n.n_strokes) == ("\xf1", "UPV_W33", 2, "tst", 1)
    np.testing.assert_array_equal(n.strokes[0], [[-1, 0], [10, -20]])
    # an error in the second POINTS line (line 5 of the file) names line 5
    path.write_text(text.replace("POINTS 1 # 7 8", "POINTS 1 # 7 8 9"), encoding="latin-1")
    with pytest.raises(ValueError, match=r"ujipenchars2.txt, line 5: POINTS announces 1 points but has 3"):
        parse_v2(path)


def test_label_and_writer_filters_select_exactly_those_samples(uji_v1_dir):
    """README counts: each of the 62 labels 22 times (11 writers x 2 sessions), 124 samples per writer;
    labels are case-sensitive ("a" and "A" are different characters)."""
    a = load_uji(1, root=uji_v1_dir, labels=["a"])
    assert len(a) == 22 and {c.label for c in a} == {"a"} and len({c.writer for c in a}) == 11
    both = load_uji(1, root=uji_v1_dir, labels=["A", "0"], writers=["w03", "w11"])
    assert len(both) == 8 and {(c.label, c.writer) for c in both} == {(l, w) for l in "A0" for w in ("w03", "w11")}
