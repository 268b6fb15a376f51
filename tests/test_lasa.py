import numpy as np
import pytest

from iocgym.datasets import lasa_names, load_lasa


def test_every_lasa_shape_loads_with_its_published_layout():
    names = lasa_names()
    assert len(names) == 30
    for name in names:
        traj = load_lasa(name)
        assert traj.states.shape == (7, 1000, 2)
        np.testing.assert_allclose(traj.states[:, -1], 0.0, atol=1e-12)  # every demo ends at the target
        t = traj.extras["t"]
        assert t.shape == (7, 1000) and np.allclose(t[:, 0], 0.0)
        # the recorded velocity agrees with a finite difference of the positions
        fd = np.gradient(traj.states, axis=1) / traj.extras["dt"][:, None, None]
        corr = np.corrcoef(fd[..., 0].ravel(), traj.extras["vel"][..., 0].ravel())[0, 1]
        assert corr > 0.995, (name, corr)


def test_short_names_and_alignment():
    g = load_lasa("G")
    assert g.labels["shape"][0] == "GShape"
    aligned = load_lasa("gshape", align_end=True)
    np.testing.assert_allclose(aligned.states, g.states)


def test_unknown_shape_lists_what_exists():
    with pytest.raises(ValueError, match="available: .*GShape"):
        load_lasa("Omega")


@pytest.mark.parametrize("name", [None, 7, b"GShape", ["G"]])
def test_non_string_shape_name_is_a_clear_error(name):
    with pytest.raises(ValueError, match="must be a LASA shape name"):
        load_lasa(name)
