import pytest

from mesh_mcl_ros.config import Config, SCHEMA_VERSION, unflatten
from mesh_mcl_ros.errors import ConfigError


def test_roundtrip_yaml(tmp_path):
    cfg = Config()
    cfg.set('filter.num_particles', 500)
    cfg.set('sensor.pattern', 'velodyne_vlp16')
    cfg.dump(tmp_path / 'c.yaml')
    back = Config.load(tmp_path / 'c.yaml')
    assert back == cfg
    assert back.to_dict()['schema_version'] == SCHEMA_VERSION


def test_flat_names_and_unflatten():
    flat = Config().flat()
    assert flat['filter.num_particles'] == 1000
    assert flat['filter.kappa_s2r'] == 0.5
    cfg = Config.from_dict(unflatten({'filter.num_particles': 42}))
    assert cfg.filter.num_particles == 42


def test_ros_params_file(tmp_path):
    p = tmp_path / 'p.yaml'
    p.write_text('localizer:\n  ros__parameters:\n    filter.kappa_s2r: 0.25\n'
                 '    filter:\n      inject_k: 3\n')
    cfg = Config.load(p)
    assert cfg.filter.kappa_s2r == 0.25
    assert cfg.filter.inject_k == 3


@pytest.mark.parametrize('name,value', [
    ('filter.num_particles', 'many'),
    ('filter.num_particles', 1.5),
    ('filter.use_confidence', 'yes'),
    ('filter.nope', 1),
    ('nosection.x', 1),
    ('num_particles', 1),
])
def test_bad_values_refused(name, value):
    with pytest.raises(ConfigError):
        Config().set(name, value)


def test_override_strings():
    cfg = Config().override(['train.lr=0.001', 'model.sa_nsamples=[8, 8, 8]'])
    assert cfg.train.lr == pytest.approx(1e-3)
    assert cfg.model.sa_nsamples == [8, 8, 8]


def test_wrong_schema_version():
    with pytest.raises(ConfigError, match='schema version'):
        Config.from_dict({'schema_version': 999})
