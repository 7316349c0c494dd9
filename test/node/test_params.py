"""Parameter declarations (no DDS): config/orstereo.yaml holds exactly the declared defaults,
descriptors carry ranges, and check_change gives reasons (test_param_source.py checks the
running node, the docs and the command lines against the same table)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rcl_interfaces.msg import ParameterType

from orstereo_ros.engine.engine import EngineConfig
from orstereo_ros.errors import ConfigError
from orstereo_ros.ros.parameters import table as P

CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'orstereo.yaml'


def test_config_yaml_holds_exactly_the_declared_defaults():
    values = yaml.safe_load(CONFIG.read_text())['/**']['ros__parameters']
    assert values == {spec.name: spec.default for spec in P.PARAMS}


def test_default_backend_is_orstereo_with_the_shipped_weights():
    assert (P.SPECS['backend'].default, P.SPECS['weights'].default) == ('orstereo', '')


def test_engine_parameters_are_the_engine_settings_with_their_defaults():
    cfg = EngineConfig()
    assert P.ENGINE_PARAMS == ('weights', 'device', 'precision', 'runtime', 'onnx_dir',
                               'phase1_width', 'patch_size', 'patch_overlap',
                               'phase1_iterations', 'phase2_iterations', 'patch_batch',
                               'phase2_tiles', 'phase2_fraction', 'phase2_guard',
                               'phase2_guard_margin', 'phase2_guard_change', 'initializer',
                               'sgbm_guard', 'sgbm_guard_margin', 'max_disparity')
    assert P.engine_config({s.name: s.default for s in P.PARAMS}) == cfg
    for name in P.ENGINE_PARAMS:
        assert P.SPECS[name].default == getattr(cfg, name), name
    assert 'rru_iterations' not in P.SPECS and 'rru_iterations' in P.REMOVED


def test_descriptors_carry_types_ranges_and_read_only_flags():
    d = P.descriptor(P.SPECS['phase1_width'])
    assert d.type == ParameterType.PARAMETER_INTEGER and not d.read_only
    assert (d.integer_range[0].from_value, d.integer_range[0].to_value,
            d.integer_range[0].step) == (64, 8192, 32)
    d = P.descriptor(P.SPECS['occlusion_threshold'])
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == \
        (0.0, 1.0)
    assert P.descriptor(P.SPECS['queue_size']).read_only
    assert P.descriptor(P.SPECS['backend']).additional_constraints == \
        'one of orstereo, orstereo_phase1, sgbm'
    assert all(spec.description for spec in P.PARAMS)


def test_static_parameters_are_the_matcher_sync_and_camera_info_options():
    static = {spec.name for spec in P.PARAMS if not spec.live}
    assert static == {'backend', 'weights', 'device', 'precision', 'runtime', 'onnx_dir',
                      'queue_size',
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


def test_engine_changes_are_the_settings_that_differ():
    defaults = {spec.name: spec.default for spec in P.PARAMS}
    new = {**defaults, 'phase1_iterations': 3, 'phase2_iterations': 3, 'patch_batch': 2,
           'use_color': False}
    assert P.engine_changes(defaults, new) == \
        {'phase1_iterations': 3, 'phase2_iterations': 3, 'patch_batch': 2}
    # the disparity window is the engine's max_disparity
    assert P.engine_changes(defaults, {**defaults, 'min_disparity': 8,
                                       'disparity_range': 24}) == {'max_disparity': 32}
    assert P.check_change('patch_size', 96, {**defaults, 'patch_overlap': 60}) == \
        'patch_overlap: expected <= patch_size/2 = 48, got 60'
    assert P.check_change('patch_size', 96, defaults) is None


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
