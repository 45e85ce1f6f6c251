"""Physical parameters: the defaults of docs/conventions.md, TOML loading and its refusals, the vector layout."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from model import LAYOUT, ParamError, Params
from model.params import mirror_vector

# The parameter table of docs/conventions.md (paper Table 1).
TABLE = {
    "m_body": 20.0, "l_body": 0.50,
    "m_thigh_l": 10.0, "m_thigh_r": 10.0, "l_thigh_l": 0.40, "l_thigh_r": 0.40,
    "m_shank_l": 10.0, "m_shank_r": 10.0, "l_shank_l": 0.40, "l_shank_r": 0.40,
    "w_heel": 0.15, "w_toe": 0.15, "g": 9.81,
}


def write(tmp_path, text, name="robot.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_defaults_are_the_model_table(p_default):
    p = Params()
    assert set(LAYOUT) == set(TABLE) and len(LAYOUT) == len(TABLE)
    for name, value in TABLE.items():
        assert getattr(p, name) == value, name
    assert p.vector() == [TABLE[n] for n in LAYOUT]
    np.testing.assert_array_equal(p_default, [TABLE[n] for n in LAYOUT])


def test_parameter_vector_size_matches_the_compiled_functions(fns):
    for name, f in fns.items():
        if "p" in f.name_in():
            assert f.size1_in(f.index_in("p")) == len(LAYOUT), name


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Params().m_body = 1.0


def test_toml_top_level_and_robot_table(tmp_path):
    p = Params.from_toml(write(tmp_path, "m_body = 25\nl_shank_l = 0.42\ng = 9.8\n"))
    assert p.m_body == 25.0 and isinstance(p.m_body, float)
    assert p.l_shank_l == 0.42 and p.l_shank_r == 0.40 and p.g == 9.8
    assert p.m_thigh_l == 10.0  # untouched fields keep their defaults
    q = Params.from_toml(str(write(tmp_path, "[robot]\nm_body = 25\nl_shank_l = 0.42\ng = 9.8\n", "b.toml")))
    assert q == p
    assert Params.from_toml(write(tmp_path, "", "empty.toml")) == Params()


def test_paired_names_set_both_legs(tmp_path):
    p = Params.from_toml(write(tmp_path, "m_thigh = 12.5\nl_shank = 0.45\n"))
    assert p.m_thigh_l == p.m_thigh_r == 12.5
    assert p.l_shank_l == p.l_shank_r == 0.45
    f = Params.from_fields(m_shank=11.0, l_thigh=0.38)
    assert f.m_shank_l == f.m_shank_r == 11.0 and f.l_thigh_l == f.l_thigh_r == 0.38
    # A single leg can be set on its own (model-error studies perturb legs apart).
    g = Params.from_fields(m_shank_r=9.0)
    assert g.m_shank_r == 9.0 and g.m_shank_l == 10.0


@pytest.mark.parametrize("text, match", [
    ("m_bodyy = 20\n", "unknown parameter 'm_bodyy'"),
    ("[robot]\nl_thighs = 0.4\n", "unknown parameter 'l_thighs'"),
    ("m_body = -1.0\n", "m_body"),
    ("m_thigh = -3\n", "m_thigh_l"),
    ("l_shank_r = 0.0\n", "l_shank_r"),
    ("w_toe = nan\n", "w_toe"),
    ("g = inf\n", "'g'"),
    ("w_heel = -inf\n", "w_heel"),
    ("m_body = \"heavy\"\n", "m_body.*number"),
    ("l_body = true\n", "l_body.*number"),
    ("m_shank_l = [10, 11]\n", "m_shank_l"),
])
def test_bad_field_values_are_refused_by_name(tmp_path, text, match):
    path = write(tmp_path, text)
    with pytest.raises(ParamError, match=match) as info:
        Params.from_toml(path)
    assert str(path) in str(info.value)  # the message also says which file


def test_bad_toml_syntax_is_refused(tmp_path):
    path = write(tmp_path, "m_body = = 20\n")
    with pytest.raises(ParamError, match="not valid TOML"):
        Params.from_toml(path)


def test_non_utf8_file_is_refused_as_bad_toml(tmp_path):
    """TOML is UTF-8 by definition; a file that is not must be refused like any other bad TOML."""
    path = tmp_path / "latin1.toml"
    path.write_bytes("# d\xe9faut\nm_body = 20\n".encode("latin-1"))
    with pytest.raises(ParamError, match="latin1.toml"):
        Params.from_toml(path)


def test_unreadable_path_is_refused(tmp_path):
    """A path that exists but is not a readable file (here a directory) is a ParamError naming it."""
    path = tmp_path / "conf.toml"
    path.mkdir()
    with pytest.raises(ParamError, match="conf.toml"):
        Params.from_toml(path)


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(ParamError, match="does not exist"):
        Params.from_toml(tmp_path / "nowhere.toml")


def test_param_error_is_a_value_error():
    with pytest.raises(ValueError):
        Params(m_body=-2.0)


def test_vector_round_trip(make_rng):
    rng = make_rng(0)
    p = Params().vector()
    assert Params.from_vector(p) == Params()
    for _ in range(5):
        v = list(np.array(p) * rng.uniform(0.9, 1.1, len(p)))
        P = Params.from_vector(v)
        assert P.vector() == v
        assert [getattr(P, n) for n in LAYOUT] == v
        assert Params.from_vector(np.array(v)) == P


@pytest.mark.parametrize("n", [0, len(LAYOUT) - 1, len(LAYOUT) + 1])
def test_wrong_length_vector_is_refused(n):
    with pytest.raises(ParamError, match=f"{len(LAYOUT)} entries"):
        Params.from_vector([1.0] * n)


def test_from_vector_refuses_non_physical_entries():
    v = Params().vector()
    v[LAYOUT.index("l_thigh_r")] = -0.4
    with pytest.raises(ParamError, match="l_thigh_r"):
        Params.from_vector(v)


def test_mirror_vector_swaps_the_legs():
    P = Params(m_thigh_l=1.0, m_thigh_r=2.0, m_shank_l=3.0, m_shank_r=4.0,
               l_thigh_l=0.1, l_thigh_r=0.2, l_shank_l=0.3, l_shank_r=0.4)
    M = Params.from_vector(mirror_vector(P.vector()))
    assert (M.m_thigh_l, M.m_thigh_r, M.m_shank_l, M.m_shank_r) == (2.0, 1.0, 4.0, 3.0)
    assert (M.l_thigh_l, M.l_thigh_r, M.l_shank_l, M.l_shank_r) == (0.2, 0.1, 0.4, 0.3)
    assert (M.m_body, M.l_body, M.w_heel, M.w_toe, M.g) == (P.m_body, P.l_body, P.w_heel, P.w_toe, P.g)
    assert mirror_vector(mirror_vector(P.vector())) == P.vector()
