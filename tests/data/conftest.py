"""Session fixtures: the nuScenes and Argoverse 2 sensor-log layouts of ``sensor_fixtures.py``."""
import pytest

from tests.data import sensor_fixtures as _fx


@pytest.fixture(scope="session")
def nuscenes_root(tmp_path_factory):
    return _fx.write_nuscenes(tmp_path_factory.mktemp("nuscenes"))


@pytest.fixture(scope="session")
def av2_log(tmp_path_factory):
    return _fx.write_av2(tmp_path_factory.mktemp("av2_sensor"))
