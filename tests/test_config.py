from pathlib import Path

import pytest

from objectmap.config import Config, ConfigError, load_config

ROOT = Path(__file__).resolve().parents[1]


def test_default_yaml_equals_builtin_defaults():
    assert load_config(ROOT / "configs" / "default.yaml") == Config()


def test_paper_values():
    cfg = Config()
    o = cfg.objects
    assert o.individuation.delta_I_m == 0.5
    assert (o.tracking.delta_T_m, o.tracking.delta_R_m) == (1.0, 0.01)
    assert o.tracking.missing_frames_tolerated == 2
    assert (o.shape.delta_M, o.shape.delta_N, o.shape.pose_buckets) == (0.5, 0.1, 6)
    assert o.categorization.delta_C == 0.33


def test_override_types_are_parsed():
    cfg = load_config(overrides=["objects.tracking.delta_T_m=0.8", "slam.loop_closure.enabled=false", "slam.matcher.name=icp"])
    assert cfg.objects.tracking.delta_T_m == 0.8
    assert cfg.slam.loop_closure.enabled is False
    assert cfg.slam.matcher.name == "icp"


@pytest.mark.parametrize(
    "override, words",
    [
        ("grid.resolution_m=-1", ["grid.resolution_m", "≥ 0.005", "--set grid.resolution_m=-1"]),
        ("objects.tracking.delta_T_m=abc", ["objects.tracking.delta_T_m", "number"]),
        ("slam.matcher.name=magic", ["slam.matcher.name", "correlative", "icp"]),
        ("objects.shape.colour=red", ["objects.shape.colour", "unknown key"]),
        ("objects.shape.delta_M=2", ["objects.shape.delta_M", "≤ 1"]),
    ],
)
def test_bad_override_names_the_key_and_what_is_allowed(override, words):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    for w in words:
        assert w in str(err.value)


def test_bad_file_names_the_file_and_key(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("grid:\n  resolution_m: 0.05\n  rez: 3\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: grid\.rez: unknown key"):
        load_config(f)


def test_invalid_yaml_names_the_line(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("grid:\n  resolution_m: [0.05\n")
    with pytest.raises(ConfigError, match=r"c\.yaml:\d+: not valid YAML"):
        load_config(f)


def test_top_level_must_be_mapping(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(f)


def test_override_needs_equals():
    with pytest.raises(ConfigError, match="section.key=value"):
        load_config(overrides=["grid.resolution_m"])


def test_digest_changes_with_config():
    assert Config().digest() == Config().digest()
    assert load_config(overrides=["grid.resolution_m=0.1"]).digest() != Config().digest()
