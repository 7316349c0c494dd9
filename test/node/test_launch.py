"""launch/orstereo.launch.py: arguments and the node they produce. `launch` / `launch_ros` are
not installed here, so the file runs against small stand-ins that record what it builds; with a
ROS install the real classes are used as well."""

from __future__ import annotations

import ast
import importlib.util
import sys
import types
from pathlib import Path

import pytest

LAUNCH_FILE = Path(__file__).resolve().parents[2] / 'launch' / 'orstereo.launch.py'


class _Recorder:
    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name: str) -> None:
        self.name = name

    def perform(self, context) -> str:
        return context.launch_configurations[self.name]


def _stub_modules() -> dict[str, types.ModuleType]:
    launch = types.ModuleType('launch')
    launch.LaunchDescription = type('LaunchDescription', (_Recorder,), {})
    launch.LaunchContext = type('LaunchContext', (), {})
    actions = types.ModuleType('launch.actions')
    actions.DeclareLaunchArgument = type('DeclareLaunchArgument', (_Recorder,), {})
    actions.OpaqueFunction = type('OpaqueFunction', (_Recorder,), {})
    substitutions = types.ModuleType('launch.substitutions')
    substitutions.LaunchConfiguration = _LaunchConfiguration
    launch_ros = types.ModuleType('launch_ros')
    ros_actions = types.ModuleType('launch_ros.actions')
    ros_actions.Node = type('Node', (_Recorder,), {})
    ament = types.ModuleType('ament_index_python.packages')
    ament.get_package_share_directory = lambda name: f'/opt/ros/jazzy/share/{name}'
    return {'launch': launch, 'launch.actions': actions, 'launch.substitutions': substitutions,
            'launch_ros': launch_ros, 'launch_ros.actions': ros_actions,
            'ament_index_python.packages': ament}


def _load(name: str = 'orstereo_launch') -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def stubbed(monkeypatch):
    for name, module in _stub_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    module = _load()
    description = module.generate_launch_description()
    entities = description.args[0]
    declared = {e.args[0]: e.kwargs['default_value'] for e in entities
                if type(e).__name__ == 'DeclareLaunchArgument'}
    opaque = next(e for e in entities if type(e).__name__ == 'OpaqueFunction')

    def node_for(**overrides: str):
        context = types.SimpleNamespace(launch_configurations={**declared, **overrides})
        (node,) = opaque.kwargs['function'](context)
        return node.kwargs
    return declared, node_for


def test_launch_file_parses_and_defines_generate_launch_description():
    tree = ast.parse(LAUNCH_FILE.read_text())
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert {'generate_launch_description', 'launch_setup'} <= names


def test_launch_arguments_are_stereo_image_proc_style_with_shipped_defaults(stubbed):
    declared, _ = stubbed
    assert declared['namespace'] == '' and declared['left_namespace'] == 'left'
    assert declared['right_namespace'] == 'right'
    assert declared['params_file'] == '/opt/ros/jazzy/share/orstereo_ros/config/orstereo.yaml'
    assert {'backend', 'weights', 'device', 'approximate_sync', 'always_process',
            'use_sim_time', 'disparity_topic', 'points2_topic', 'depth_image_rect_topic',
            'depth_camera_info_topic', 'image_transport'} \
        <= set(declared)


def test_default_launch_remaps_inputs_into_left_and_right_namespaces(stubbed):
    _, node_for = stubbed
    node = node_for()
    assert (node['package'], node['executable'], node['name']) == \
        ('orstereo_ros', 'stereo_node', 'stereo_node')
    assert node['namespace'] == ''
    assert node['remappings'] == [
        ('left/image_rect', 'left/image_rect'),
        ('left/image_rect/compressed', 'left/image_rect/compressed'),
        ('left/image_rect_color', 'left/image_rect_color'),
        ('left/image_rect_color/compressed', 'left/image_rect_color/compressed'),
        ('left/camera_info', 'left/camera_info'),
        ('right/image_rect', 'right/image_rect'),
        ('right/image_rect/compressed', 'right/image_rect/compressed'),
        ('right/camera_info', 'right/camera_info')]
    assert node['parameters'] == ['/opt/ros/jazzy/share/orstereo_ros/config/orstereo.yaml',
                                  {'use_sim_time': False}]


def test_launch_arguments_move_topics_and_override_parameters(stubbed):
    _, node_for = stubbed
    node = node_for(namespace='stereo', left_namespace='/cam/left/', right_namespace='cam_r',
                    backend='sgbm', always_process='true', points2_topic='cloud',
                    params_file='/tmp/p.yaml', use_sim_time='true')
    assert node['namespace'] == 'stereo'
    assert node['remappings'] == [
        ('left/image_rect', '/cam/left/image_rect'),
        ('left/image_rect/compressed', '/cam/left/image_rect/compressed'),
        ('left/image_rect_color', '/cam/left/image_rect_color'),
        ('left/image_rect_color/compressed', '/cam/left/image_rect_color/compressed'),
        ('left/camera_info', '/cam/left/camera_info'),
        ('right/image_rect', 'cam_r/image_rect'),
        ('right/image_rect/compressed', 'cam_r/image_rect/compressed'),
        ('right/camera_info', 'cam_r/camera_info'),
        ('points2', 'cloud')]
    assert node['parameters'] == ['/tmp/p.yaml', {'backend': 'sgbm', 'always_process': True,
                                                  'use_sim_time': True}]


def test_launch_file_builds_with_the_real_launch_packages():
    if importlib.util.find_spec('launch_ros') is None:
        pytest.skip('launch_ros is not installed (ROS install only)')
    import launch

    module = _load('orstereo_launch_real')
    description = module.generate_launch_description()
    context = launch.LaunchContext()
    for entity in description.entities:
        if type(entity).__name__ == 'DeclareLaunchArgument':
            context.launch_configurations[entity.name] = entity.default_value[0].text
    (node,) = module.launch_setup(context)
    assert node.node_executable == 'stereo_node'
