"""Parameter declarations (no DDS): config/orstereo.yaml holds exactly the declared defaults,
descriptors carry ranges, and check_change gives reasons."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rcl_interfaces.msg import ParameterType

from orstereo_ros.engine.engine import EngineConfig
from orstereo_ros.errors import ConfigError
from orstereo_ros.ros import params as P

CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'orstereo.yaml'


def test_config_yaml_holds_exactly_the_declared_defaults():
    values = yaml.safe_load(CONFIG.read_text())['/**']['ros__parameters']
    assert values == {spec.name: spec.default for spec in P.PARAMS}


def test_default_backend_is_orstereo_with_the_shipped_weights():
    assert (P.SPECS['backend'].default, P.SPECS['weights'].default) == ('orstereo', '')


def test_default_engine_parameters_match_the_engine_defaults():
    cfg = EngineConfig()
    for name in ('phase1_width', 'patch_size', 'patch_overlap', 'patch_batch', 'initializer',
                 'max_disparity'):
        assert P.SPECS[name].default == getattr(cfg, name), name
    assert P.SPECS['rru_iterations'].default == [cfg.phase1_iterations, cfg.phase2_iterations]


def test_descriptors_carry_types_ranges_and_read_only_flags():
    d = P.SPECS['phase1_width'].descriptor()
    assert d.type == ParameterType.PARAMETER_INTEGER and not d.read_only
    assert (d.integer_range[0].from_value, d.integer_range[0].to_value,
            d.integer_range[0].step) == (64, 8192, 32)
    d = P.SPECS['occlusion_threshold'].descriptor()
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == \
        (0.0, 1.0)
    assert P.SPECS['queue_size'].descriptor().read_only
    assert P.SPECS['backend'].descriptor().additional_constraints == \
        'one of orstereo, orstereo_phase1, sgbm'
    assert P.SPECS['rru_iterations'].descriptor().type == \
        ParameterType.PARAMETER_INTEGER_ARRAY
    assert all(spec.description for spec in P.PARAMS)


def test_static_parameters_are_the_matcher_sync_and_camera_info_options():
    static = {spec.name for spec in P.PARAMS if not spec.live}
    assert static == {'backend', 'weights', 'device', 'precision', 'queue_size',
                      'approximate_sync', 'approximate_sync_tolerance_seconds',
                      'cache_camera_info', 'image_transport', 'use_system_default_qos'}


@pytest.mark.parametrize(('name', 'value', 'reason'), [
    ('device', 'gpu', "device: expected auto, cpu, cuda or cuda:N, got 'gpu'"),
    ('precision', 'fp8', "precision: expected one of ['fp32', 'fp16', 'bf16'], got 'fp8'"),
    ('point_cloud_stride', 0, 'point_cloud_stride: expected a value in [1, 64], got 0'),
    ('patch_size', 100, 'patch_size: expected a multiple of 32, got 100'),
    ('patch_overlap', 257, 'patch_overlap: expected <= patch_size/2 = 256, got 257'),
])
def test_check_change_names_the_reason(name, value, reason):
    defaults = {spec.name: spec.default for spec in P.PARAMS}
    assert P.check_change(name, value, defaults) == reason


def test_check_change_accepts_valid_values_and_unknown_names():
    defaults = {spec.name: spec.default for spec in P.PARAMS}
    assert P.check_change('device', 'cuda:1', defaults) is None
    assert P.check_change('max_depth', 0.0, {**defaults, 'min_depth': 3.0}) is None
    assert P.check_change('use_sim_time', True, defaults) is None


def test_engine_changes_split_rru_iterations_per_phase():
    assert P.engine_changes({'rru_iterations': [3], 'patch_batch': 2, 'use_color': False}) == \
        {'phase1_iterations': 3, 'phase2_iterations': 3, 'patch_batch': 2}
    assert P.engine_changes({'rru_iterations': [4, 6]}) == \
        {'phase1_iterations': 4, 'phase2_iterations': 6}
    assert P.check_engine_config(EngineConfig(), {'patch_size': 96, 'patch_overlap': 60}) == \
        'patch_overlap must be in [0, patch_size/2=48], got 60'
    assert P.check_engine_config(EngineConfig(), {'patch_size': 96}) is None


def test_disparity_window_is_min_plus_range_or_max_disparity():
    defaults = {spec.name: spec.default for spec in P.PARAMS}
    assert P.disparity_window(defaults) == (0, 256)
    assert P.disparity_window({**defaults, 'min_disparity': 8}) == (8, 256)
    assert P.disparity_window({**defaults, 'min_disparity': 8, 'disparity_range': 24}) == (8, 32)
    assert P.disparity_window({**defaults, 'disparity_range': 64, 'max_disparity': 1}) == (0, 64)


@pytest.mark.parametrize(('name', 'value', 'values'), [
    ('min_disparity', 256, {}),
    ('max_disparity', 8, {'min_disparity': 8}),
    ('disparity_range', 4090, {'min_disparity': 8}),
])
def test_disparity_window_is_checked_with_one_rule(name, value, values):
    current = {**{spec.name: spec.default for spec in P.PARAMS}, **values}
    reason = P.check_change(name, value, current)
    merged = {**current, name: value}
    assert reason == (
        f'disparity range: expected min_disparity < upper end <= 4096 (upper end = '
        f'min_disparity + disparity_range, or max_disparity when disparity_range is 0), got '
        f'min_disparity {merged["min_disparity"]}, disparity_range {merged["disparity_range"]}, '
        f'max_disparity {merged["max_disparity"]}')
    with pytest.raises(ConfigError, match=r'^disparity range: expected min_disparity < upper'):
        P.disparity_window(merged)
