"""Shipped presets by name (``--config square4``, ``rip/square4``), ``mnslice presets``, and the
presets and models found as package data (the same files as ``configs/`` and ``models/``)."""

from __future__ import annotations

import tomllib

import pytest

from mnslice import ripstudy, shipped
from mnslice.cli import main
from mnslice.config import config_path, load_config
from mnslice.errors import ConfigError

from _paths import CONFIGS, MODELS

NAMES = ["linear2", "mixed4", "single", "square4", "triangle3",
         "rip/linear2", "rip/single", "rip/square4", "rip/triangle3"]


@pytest.fixture(autouse=True)
def _outside_the_repo(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)   # a relative configs/... would not be found from here


def test_package_data_is_the_repository_folders():
    assert shipped.presets_dir().resolve() == CONFIGS.resolve()
    assert shipped.models_dir().resolve() == MODELS.resolve()
    assert ripstudy.MODELS == shipped.models_dir() and ripstudy.CONFIGS == shipped.presets_dir() / "rip"
    assert shipped.preset_names() == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_a_preset_by_name_is_its_file(name):
    assert config_path(name) == shipped.presets_dir() / f"{name}.toml"
    assert load_config(name) == load_config(CONFIGS / f"{name}.toml")


def test_a_file_as_given_wins_over_a_preset(tmp_path):
    (tmp_path / "square4").write_text('[head]\nnozzles = 2\npitch = 30.0\n')
    assert load_config("square4").head.nozzles == 2
    assert load_config("./square4").head.pitch == 30.0


@pytest.mark.parametrize("given", ["square5", "square4.toml", "configs/square4.toml", "rip/nope", "rip"])
def test_neither_a_file_nor_a_preset(given, capsys):
    with pytest.raises(ConfigError, match=r"^config file not found: "):
        config_path(given)
    assert main(["firmware", "--config", given]) == 2
    err = capsys.readouterr().err
    assert err == (f"error: config file not found: {given} (nor a preset: linear2, mixed4, single, square4, "
                   "triangle3, rip/linear2, rip/single, rip/square4, rip/triangle3)\n")


def test_presets_command(capsys):
    assert main(["presets"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["preset", "nozzles", "layout", "description"]
    rows = [line.split(maxsplit=3) for line in lines[1:]]
    assert [r[0] for r in rows] == NAMES
    for name, nozzles, layout, description in rows:
        head = tomllib.loads((CONFIGS / f"{name}.toml").read_text())["head"]
        assert (int(nozzles), layout) == (head["nozzles"], head["layout"])
        assert (CONFIGS / f"{name}.toml").read_text().startswith(f"# {description}")
    assert rows[NAMES.index("square4")][3].startswith("E3D Kraken")


def test_every_config_option_takes_a_name(tmp_path, capsys):
    out = tmp_path / "cube.gcode"
    assert main([str(MODELS / "cube_10.stl"), "--config", "linear2", "-o", str(out), "-q", "--jobs", "1"]) == 0
    assert "; mnslice:nozzles = 2" in out.read_text()
    assert main(["simulate", str(out), "--json", "--config", "rip/linear2", "--jobs", "1"]) == 0
    assert main(["firmware", "--config", "linear2"]) == 0
    assert "E4:5" in capsys.readouterr().out
    assert main(["batch", str(MODELS / "cube_10.stl"), "--config", "single", "--config", "linear2",
                 "--baseline", "single", "--out", str(tmp_path / "b"), "-q", "--jobs", "1"]) == 0
    assert sorted(p.name for p in (tmp_path / "b").glob("*.gcode")) == ["cube_10__linear2.gcode",
                                                                         "cube_10__single.gcode"]
    assert (tmp_path / "b" / "cube_10__linear2.gcode").read_bytes() == out.read_bytes()
