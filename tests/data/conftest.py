"""Session fixtures: the nuScenes and Argoverse 2 sensor-log layouts of ``sensor_fixtures.py``."""
import importlib.util
from pathlib import Path

import pytest


def load_sensor_fixtures():
    """The ``sensor_fixtures`` helper module (tests are imported by path, not as a package)."""
    spec = importlib.util.spec_from_file_location("_data_sensor_fixtures", Path(__file__).with_name("sensor_fixtures.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_fx = load_sensor_fixtures()


@pytest.fixture(scope="session")
def nuscenes_root(tmp_path_factory):
    return _fx.write_nuscenes(tmp_path_factory.mktemp("nuscenes"))


@pytest.fixture(scope="session")
def av2_log(tmp_path_factory):
    return _fx.write_av2(tmp_path_factory.mktemp("av2_sensor"))
