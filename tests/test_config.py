import numpy as np
import pytest
from typer.testing import CliRunner

from furrow.cli import app
from furrow.config import FurrowConfig, config_hash, dump_config, load_config
from furrow.errors import ConfigError


def test_husky_preset_matches_paper_table1():
    v = FurrowConfig().vehicle
    assert (v.track_m, v.wheelbase_m, v.weight_n, v.wheel_radius_m) == (0.54, 0.70, 313.6, 0.165)
    assert (v.torque_constant_nm_a, v.gear_ratio) == (0.044, 78.71)
    assert (v.qv_stiffness_n_m, v.qv_damping_n_s_m, v.qv_sprung_mass_kg) == (10_000, 200, 8)
    assert v.wheel_order == ("front_left", "rear_left", "front_right", "rear_right")


def test_yaml_round_trip(tmp_path):
    cfg = FurrowConfig()
    cfg.patches.travel_m = 0.5
    p = tmp_path / "c.yaml"
    p.write_text(dump_config(cfg))
    back = load_config(p)
    assert back == cfg
    assert config_hash(back) == config_hash(cfg)


def test_preset_by_name(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("vehicle: {preset: husky_a200, cog_height_m: 0.3}\n")
    cfg = load_config(p)
    assert cfg.vehicle.cog_height_m == 0.3 and cfg.vehicle.weight_n == 313.6


def test_misspelt_key_names_it(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("vehicle:\n  trak_m: 0.6\n")
    with pytest.raises(ConfigError, match=r"unknown key 'vehicle.trak_m'"):
        load_config(p)


def test_misspelt_key_cli_exit_1(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("patchez: {}\n")
    import subprocess
    import sys

    from furrow.cli import main

    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "from furrow.cli import main; main()",
            "config",
            "dump",
            "-c",
            str(p),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1
    assert "unknown key 'patchez'" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    del main


def test_config_dump_cli():
    r = CliRunner().invoke(app, ["config", "dump"])
    assert r.exit_code == 0 and "wheel_radius_m: 0.165" in r.output


def test_T_body_cam_looks_forward_and_down():
    T = FurrowConfig().sensors.T_body_cam()
    z_opt_in_body = T[:3, 2]
    assert z_opt_in_body[0] > 0.9 and z_opt_in_body[2] < -0.3  # forward and 20 deg down
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))


YAML_BOOL_WORDS = {"off", "on", "yes", "no", "true", "false"}
"""Words that YAML 1.1 (PyYAML) reads unquoted as booleans."""


def _yaml_bool_fields(model=FurrowConfig, path=()):
    """(dotted path, word) for every Literal setting of the config tree with a value that YAML
    reads as a boolean."""
    from typing import Literal, get_args, get_origin

    from pydantic import BaseModel

    def walk(tp):
        if get_origin(tp) is Literal:
            yield from get_args(tp)
        for arg in get_args(tp):
            yield from walk(arg)

    def models(tp):
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            yield tp
        for arg in get_args(tp):
            yield from models(arg)

    for name, info in model.model_fields.items():
        for word in walk(info.annotation):
            if isinstance(word, str) and word.lower() in YAML_BOOL_WORDS:
                yield ".".join((*path, name)), word
        for sub in models(info.annotation):
            yield from _yaml_bool_fields(sub, (*path, name))


BOOL_WORD_FIELDS = sorted(set(_yaml_bool_fields()))


def test_the_yaml_boolean_fields_are_found():
    assert ("graph.gnss_bias", "off") in BOOL_WORD_FIELDS
    assert ("graph.vo_scale", "off") in BOOL_WORD_FIELDS


@pytest.mark.parametrize(("dotted", "word"), BOOL_WORD_FIELDS)
def test_yaml_boolean_word_is_the_setting(tmp_path, dotted, word):
    """``gnss_bias: off`` unquoted (YAML reads False) means "off", and the resolved config
    written back out reloads the same."""
    *sections, key = dotted.split(".")
    text = "".join(f"{'  ' * i}{s}:\n" for i, s in enumerate(sections))
    text += f"{'  ' * len(sections)}{key}: {word}\n"
    p = tmp_path / "c.yaml"
    p.write_text(text)
    cfg = load_config(p)
    node = cfg
    for part in dotted.split("."):
        node = getattr(node, part)
    assert node == word
    back = tmp_path / "resolved.yaml"
    back.write_text(dump_config(cfg))
    assert load_config(back) == cfg


def test_yaml_true_is_refused_where_there_is_no_on(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("graph: {gnss_bias: on}\n")
    with pytest.raises(ConfigError, match=r"graph\.gnss_bias: Input should be 'auto', 'off'"):
        load_config(p)
