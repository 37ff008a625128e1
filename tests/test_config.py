import tomllib

import pytest

from legmocap.config import Config, config_from_dict, dump_toml, load_config
from legmocap.errors import ConfigError


def test_defaults_are_thesis_values():
    c = Config()
    assert c.model.voxel_size_m == 0.002
    assert c.model.hip_plane_margin_m == 0.05
    assert c.preprocess.outlier_neighbours == 150
    assert c.preprocess.outlier_mean_distance_m == 0.01
    assert c.track.filter_cutoff_hz == 2.0
    assert c.track.filter_order == 2
    assert c.track.complex_tolerance == 0.005
    assert c.track.complex_penalty_weight == 100.0


def test_dump_round_trips():
    text = dump_toml()
    assert config_from_dict(tomllib.loads(text)) == Config()


def test_override_and_frozen(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[model]\nvoxel_size_m = 0.004\n[track]\nsolver = 'complex'\n")
    c = load_config(p)
    assert c.model.voxel_size_m == 0.004
    assert c.track.solver == "complex"
    assert c.preprocess == Config().preprocess
    with pytest.raises(AttributeError):
        c.model.voxel_size_m = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    "text, words",
    [
        ("[model]\nvoxel_size = 0.1\n", "voxel_size"),
        ("[modle]\n", "modle"),
        ("[model]\nvoxel_size_m = -1.0\n", "voxel_size_m"),
        ("[model]\nvoxel_size_m = 'big'\n", "voxel_size_m"),
        ("[track]\nsolver = 'magic'\n", "solver"),
        ("[track]\nmax_iterations = 2.5\n", "max_iterations"),
        ("[preprocess]\nmin_depth_m = 5.0\n", "min_depth_m"),
        ("[model\n", "not valid TOML"),
    ],
)
def test_bad_config_names_the_key(tmp_path, text, words):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=words):
        load_config(p)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
