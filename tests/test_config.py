from pathlib import Path

import pytest
import yaml

from objectmap.config import (
    REFERENCE_MAX_CELLS,
    RIM_MAX_CELLS,
    Config,
    ConfigError,
    GridConfig,
    MatcherConfig,
    SmoothingConfig,
    TrackingConfig,
    closest_keys,
    default_yaml,
    load_config,
    main,
    parameters_table,
    user_keys,
    validate,
)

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
    cfg = load_config(overrides=["objects.tracking.delta_T_m=0.8", "slam.loop_closure.enabled=false", "experimental.slam.matcher.name=icp"])
    assert cfg.objects.tracking.delta_T_m == 0.8
    assert cfg.slam.loop_closure.enabled is False
    assert cfg.slam.matcher.name == "icp"


@pytest.mark.parametrize(
    "override, words",
    [
        ("grid.resolution_m=-1", ["grid.resolution_m", "≥ 0.005", "--set grid.resolution_m=-1"]),
        ("objects.tracking.delta_T_m=abc", ["objects.tracking.delta_T_m", "number"]),
        ("experimental.slam.matcher.name=magic", ["experimental.slam.matcher.name", "correlative", "icp"]),
        ("objects.shape.colour=red", ["objects.shape.colour", "unknown key"]),
        ("experimental.objects.shape.max_model_snapshots=0", ["experimental.objects.shape.max_model_snapshots", "≥ 1"]),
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


# ------------------------------------------------- generated files, layout
def test_default_yaml_is_generated_from_the_schema_and_holds_every_key():
    text = (ROOT / "configs" / "default.yaml").read_text(encoding="utf-8")
    assert text == default_yaml(), "configs/default.yaml is stale: run python -m objectmap.config --write-default"
    tree = yaml.safe_load(text)
    for written in user_keys():
        node = tree
        for part in written.split("."):
            assert isinstance(node, dict) and part in node, f"configs/default.yaml lacks {written}"
            node = node[part]
    assert Config.model_validate(tree) == Config()


def test_write_default_writes_what_the_test_holds(tmp_path):
    out = tmp_path / "default.yaml"
    assert main(["--write-default", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == default_yaml()
    assert load_config(out) == Config()


def test_parameters_doc_holds_every_key():
    text = (ROOT / "docs" / "parameters.md").read_text(encoding="utf-8")
    assert parameters_table() in text, "docs/parameters.md is stale: run python -m objectmap.config --write-docs"
    for written in user_keys():
        section, _, leaf = written.rpartition(".")
        assert f"### `{section}`" in text and f"| `{leaf}` |" in text


def test_at_most_40_keys_outside_experimental():
    users = [k for k in user_keys() if not k.startswith("experimental.")]
    assert 0 < len(users) <= 40, users
    assert len(user_keys()) == len(set(user_keys()))
    # the paper's symbols stay in the user's sections
    for k in ("objects.individuation.delta_I_m", "objects.tracking.delta_T_m", "objects.tracking.delta_R_m",
              "objects.shape.delta_M", "objects.shape.delta_N", "objects.categorization.delta_C"):
        assert k in users


def test_to_dict_puts_experimental_keys_under_experimental_and_round_trips():
    cfg = load_config(overrides=["experimental.grid.neighbour_rule=false", "grid.resolution_m=0.1"])
    tree = cfg.to_dict()
    assert "neighbour_rule" not in tree["grid"] and tree["experimental"]["grid"]["neighbour_rule"] is False
    assert tree["grid"]["resolution_m"] == 0.1
    assert cfg.grid.neighbour_rule is False  # a stage reads its own section
    assert Config.model_validate(yaml.safe_load(cfg.to_yaml())) == cfg
    assert "graph" not in tree["slam"] and "prior_xy_sigma_m" in tree["experimental"]["slam"]["graph"]


def test_digest_does_not_depend_on_the_layout():
    # The hash of the effective values, whichever section a key is written in: sweep results stay addressable.
    # (A new key changes it: grid.fold_after_submaps came with the base layer.)
    assert Config().digest() == "5b5e89a283ea94f0"


def test_experimental_key_in_the_users_section_says_where_it_moved(tmp_path):
    f = tmp_path / "old.yaml"
    f.write_text("grid:\n  neighbour_rule: false\nslam:\n  matcher:\n    icp_iterations: 5\n")
    with pytest.raises(ConfigError) as err:
        load_config(f)
    msg = str(err.value)
    assert "old.yaml: grid.neighbour_rule: moved to experimental.grid.neighbour_rule" in msg
    assert "old.yaml: slam.matcher.icp_iterations: moved to experimental.slam.matcher.icp_iterations" in msg
    with pytest.raises(ConfigError, match=r"--set slam\.graph\.final_batch=false: slam\.graph: moved to "
                                          r"experimental\.slam\.graph"):
        load_config(overrides=["slam.graph.final_batch=false"])


def test_users_key_under_experimental_is_refused():
    with pytest.raises(ConfigError, match=r"experimental\.grid\.resolution_m: not an experimental key; write it as "
                                          r"grid\.resolution_m"):
        load_config(overrides=["experimental.grid.resolution_m=0.1"])
    with pytest.raises(ConfigError, match="experimental: expected a mapping of sections"):
        load_config(overrides=["experimental=1"])


def test_old_run_folder_layout_migrates():
    old = Config().model_dump(mode="json")  # the layout before the experimental section
    old["grid"]["neighbour_rule"] = False
    old["objects"]["tracking"]["smoothing"]["enabled"] = True
    with pytest.raises(ConfigError, match="moved to experimental"):
        validate(old, "old run")
    cfg = validate(old, "old run", migrate=True)
    assert cfg.grid.neighbour_rule is False and cfg.objects.tracking.smoothing.enabled is True


def test_run_folder_reads_an_old_config_yaml(tmp_path):
    from objectmap.viz.run_folder import RunFolder

    old = Config().model_dump(mode="json")
    old["grid"]["rim_rule"] = "ever_free"
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old))
    assert RunFolder(tmp_path).config.grid.rim_rule == "ever_free"


@pytest.mark.parametrize(
    "override, expected",
    [
        ("grid.neighbor_rule=false", "grid.neighbor_rule: unknown key; did you mean experimental.grid.neighbour_rule"),
        ("slam.matcher.search_xy=1", "slam.matcher.search_xy: unknown key; did you mean slam.matcher.search_xy_m"),
        ("experimental.slam.matcher.icp_iteration=3",
         "experimental.slam.matcher.icp_iteration: unknown key; did you mean experimental.slam.matcher.icp_iterations"),
        ("experimental.grid.local.sizee=3", "did you mean experimental.grid.local.size_m"),
        ("objects.tracking.delta_t_m=1", "did you mean objects.tracking.delta_T_m"),
    ],
)
def test_unknown_key_names_the_closest_valid_ones(override, expected):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert expected in str(err.value)
    assert str(err.value).startswith(f"--set {override}: ")


def test_closest_keys_by_the_last_part_from_any_section():
    assert "experimental.objects.tracking.mover_filter" in closest_keys("objects.mover_filter")
    assert closest_keys("nothing.like.it") == []


# --------------------------------------------------------- cross-field checks
@pytest.mark.parametrize(
    "overrides, words",
    [
        (["sensor.max_range_m=0.04"], ["sensor.max_range_m = 0.04", "sensor.min_range_m = 0.05"]),
        (["sensor.min_range_m=5", "sensor.physical_max_range_m=4"],
         ["sensor.physical_max_range_m = 4", "sensor.min_range_m = 5"]),
        (["experimental.grid.log_odds_min=-1"],
         ["experimental.grid.log_odds_min = -1", "grid.unoccupied_probability", "transient"]),
        (["experimental.grid.log_odds_max=0.5"],
         ["experimental.grid.log_odds_max = 0.5", "experimental.grid.occupied_probability", "occupied"]),
        (["experimental.slam.matcher.coarse_resolution_m=0.01"],
         ["experimental.slam.matcher.coarse_resolution_m = 0.01", "experimental.slam.matcher.fine_resolution_m"]),
        (["experimental.grid.rim_width_m=0.2"], ["experimental.grid.rim_width_m = 0.2", "grid.resolution_m", "2 cells"]),
        (["experimental.slam.matcher.fine_resolution_m=0.005"],
         ["experimental.slam.matcher.max_point_range_m = 60", "experimental.slam.matcher.fine_resolution_m = 0.005",
          "64,000,000"]),
        (["experimental.slam.loop_closure.max_point_range_m=250"],
         ["experimental.slam.loop_closure.max_point_range_m = 250", "experimental.slam.loop_closure.resolution_m"]),
        (["experimental.slam.loop_closure.min_search_radius_m=9"],
         ["experimental.slam.loop_closure.min_search_radius_m = 9", "experimental.slam.loop_closure.max_search_radius_m"]),
        (["experimental.objects.tracking.smoothing.predict_in_dS=true"],
         ["experimental.objects.tracking.smoothing.predict_in_dS needs experimental.objects.tracking.smoothing.enabled"]),
    ],
)
def test_conflicting_settings_are_refused_at_load_naming_the_keys(overrides, words):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=overrides)
    msg = str(err.value)
    for w in words:
        assert w in msg
    assert msg.startswith("--set ")


def test_conflicts_in_a_file_name_the_file_one_a_line(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("sensor:\n  max_range_m: 0.01\nexperimental:\n  grid:\n    rim_width_m: 0.3\n")
    with pytest.raises(ConfigError) as err:
        load_config(f)
    lines = str(err.value).splitlines()
    assert len(lines) == 2 and all(line.startswith(f"{f}: ") for line in lines)


def test_each_load_time_check_is_one_the_stage_makes():
    """The same settings, built past the loader, fail the stage: the load-time checks are not stricter guesses."""
    from objectmap.objects.tracking import make_tracking
    from objectmap.slam.grid import OccupancyGrid
    from objectmap.slam.matching import make_matcher

    with pytest.raises(ValueError, match="coarse_resolution_m"):
        make_matcher(MatcherConfig.model_construct(**{**MatcherConfig().model_dump(), "coarse_resolution_m": 0.01}))
    for change in ({"log_odds_min": -1.0}, {"log_odds_max": 0.5}, {"rim_width_m": 0.2}):
        with pytest.raises(ValueError):
            OccupancyGrid(GridConfig.model_construct(**{**GridConfig().model_dump(), **change}))
    smoothing = SmoothingConfig.model_construct(**{**SmoothingConfig().model_dump(), "predict_in_dS": True})
    with pytest.raises(ValueError, match="predict_in_dS"):
        make_tracking(TrackingConfig().model_copy(update={"smoothing": smoothing}))


def test_stage_limits_match_the_configs():
    from objectmap.slam import grid, matching

    assert RIM_MAX_CELLS == grid._MARGIN_CELLS
    assert REFERENCE_MAX_CELLS == matching.MAX_GRID_CELLS


def test_other_schemas_get_no_config_key_suggestions(tmp_path):
    from objectmap.sweep.spec import SweepError, load_sweep

    spec = tmp_path / "s.yaml"
    spec.write_text("seedz: [1]\ndatasets:\n  - {name: lab, scenario: lab}\n")
    with pytest.raises(SweepError) as err:
        load_sweep(spec)
    assert "seedz: unknown key" in str(err.value) and "did you mean" not in str(err.value)
    spec.write_text("grid:\n  grid.neighbour_rule: [true]\ndatasets:\n  - {name: lab, scenario: lab}\n")
    with pytest.raises(SweepError, match="grid.neighbour_rule: moved to experimental.grid.neighbour_rule"):
        load_sweep(spec)
