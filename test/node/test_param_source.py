"""One source for every parameter: config/orstereo.yaml, docs/NODE.md's table and a running
node's descriptors agree with the settings' metadata; a bad value gets one message from the
node, --params-file and EngineConfig; --params-file gives process_bag, evaluate and benchmark
the config the node runs; the removed rru_iterations is an error naming what to set."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest
import yaml
from rclpy.parameter import Parameter

from benchmarks import backends as benchmark
from orstereo_ros import evaluate, process_bag
from orstereo_ros.apps.process import make_backend
from orstereo_ros.engine import EngineConfig
from orstereo_ros.errors import ConfigError
from orstereo_ros.ros.live.node import StereoNode
from orstereo_ros.ros.parameters import reference as param_docs
from orstereo_ros.ros.parameters import table as P
from test.node.harness import fresh_namespace, output_for, pair_messages, rendered

ROS_DOMAIN_ID = 84
REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'config' / 'orstereo.yaml'
NODE_DOC = REPO / 'docs' / 'NODE.md'
BEGIN, END = '<!-- parameters: python -m orstereo_ros.ros.parameters.reference --markdown -->', \
    '<!-- end of parameters -->'
PARAMS_FILE = '''
/**:
  ros__parameters:
    backend: sgbm
    patch_size: 256
    patch_overlap: 64
    phase2_iterations: 3
    patch_batch: 2
    initializer: network
    min_disparity: 8
    disparity_range: 40
    point_cloud_stride: 2
    use_color: false
    min_confidence: 0.25
    qos_overrides:
      /elsewhere/disparity: {publisher: {depth: 2}}
/**/stereo_node:
  ros__parameters:
    phase1_width: 512
other_node:
  ros__parameters:
    patch_size: 1024
'''
EXPECTED = EngineConfig(patch_size=256, patch_overlap=64, phase2_iterations=3, patch_batch=2,
                        initializer='network', phase1_width=512, max_disparity=48)


@pytest.fixture(scope='module')
def pair():
    return rendered(6, 48, 64)


def _doc_rows() -> dict[str, list[str]]:
    text = NODE_DOC.read_text()
    block = text[text.index(BEGIN) + len(BEGIN):text.index(END)].strip().splitlines()[2:]
    return dict(_row(line) for line in block)


def _row(line: str) -> tuple[str, list[str]]:
    """A row of the table -> (name, its other cells), split at the unescaped pipes
    (markdown_table writes a pipe of a text as a backslash and a pipe)."""
    cells = [c.strip().replace('\\|', '|')
             for c in re.split(r'(?<!\\)\|', line.strip().strip('|'))]
    return cells[0].strip('`'), cells[1:]


def test_a_pipe_in_a_description_stays_in_its_cell(monkeypatch):
    spec = dataclasses.replace(P.PARAMS[0], description='x | y')
    monkeypatch.setattr(param_docs, 'PARAMS', (spec,))
    row = param_docs.markdown_table().splitlines()[2]
    assert _row(row) == (spec.name, [param_docs._text(spec.default), spec.limits(),
                                     'yes' if spec.live else 'no', 'x | y'])


def _shown(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return "''" if value == '' else str(value)


def _limits(desc) -> str:
    """A descriptor's range or choices as the docs write them."""
    if desc.integer_range:
        r = desc.integer_range[0]
        return f'{r.from_value}..{r.to_value}' + (f' step {r.step}' if r.step > 1 else '')
    if desc.floating_point_range:
        r = desc.floating_point_range[0]
        return f'{r.from_value:g}..{r.to_value:g}'
    return desc.additional_constraints.removeprefix('one of ')


def _node_from_file(ros, path: Path) -> StereoNode:
    return StereoNode(namespace=fresh_namespace(), context=ros.context,
                      cli_args=['--ros-args', '--params-file', str(path)])


def test_yaml_and_docs_table_are_made_from_the_settings():
    assert CONFIG.read_text() == param_docs.yaml_text()
    values = yaml.safe_load(CONFIG.read_text())['/**']['ros__parameters']
    assert values == {spec.name: spec.default for spec in P.PARAMS}
    text = NODE_DOC.read_text()
    assert text[text.index(BEGIN) + len(BEGIN):text.index(END)].strip() == \
        param_docs.markdown_table().strip()


def test_running_node_declares_what_the_docs_and_yaml_say(ros):
    node, peer = ros.start(backend='sgbm')
    rows = _doc_rows()
    names = [spec.name for spec in P.PARAMS]
    assert list(rows) == names
    yaml_values = yaml.safe_load(CONFIG.read_text())['/**']['ros__parameters']
    descriptors = node.describe_parameters(names)
    for name, desc in zip(names, descriptors, strict=True):
        default, limits, live, meaning = rows[name]
        assert (desc.name, limits, live == 'yes') == (name, _limits(desc), not desc.read_only)
        assert meaning.replace('`', '') == desc.description
        value = node.get_parameter(name).value
        if name != 'backend':  # started as sgbm
            assert (_shown(value), value) == (default, yaml_values[name]), name
        assert desc.type == Parameter.Type.from_parameter_value(P.SPECS[name].default).value
    ros.stop(node, peer)


def test_a_bad_value_gets_one_message_from_node_params_file_and_engine_config(
        ros, pair, tmp_path, capsys):
    with pytest.raises(ConfigError) as err:
        EngineConfig(patch_overlap=300)
    reason = str(err.value)
    assert reason == 'patch_overlap: expected <= patch_size/2 = 256, got 300'
    node, peer = ros.start(backend='sgbm', max_disparity=32)
    result = node.set_parameters([Parameter('patch_overlap', value=300)])[0]
    assert (result.successful, result.reason) == (False, reason)
    assert node.get_parameter('patch_overlap').value == 32
    assert node.set_parameters([Parameter('patch_overlap', value=64)])[0].successful
    peer.listen('disparity')
    peer.wait_matched(node)
    output_for(peer, 'disparity', peer.send(pair_messages(pair)))  # it keeps running
    assert node.worker.alive and node.backend.config.patch_overlap == 64
    ros.stop(node, peer)

    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    backend: sgbm\n    patch_overlap: 300\n')
    with pytest.raises(ConfigError) as err:
        _node_from_file(ros, bad)
    assert str(err.value) == f'parameter {reason}'
    capsys.readouterr()
    assert process_bag.main(['in.mcap', '--params-file', str(bad), '--no-progress']) == 2
    assert capsys.readouterr().err.strip() == f'process_bag: {reason}'
    assert evaluate.main([str(tmp_path), '--params-file', str(bad), '--no-progress']) == 2
    assert capsys.readouterr().err.strip() == f'error: {reason}'
    with pytest.raises(SystemExit, match=f'^benchmark: {re.escape(reason)}$'):
        benchmark.main(['--params-file', str(bad)])
    assert evaluate.main([str(tmp_path), '--patch-overlap', '300', '--no-progress']) == 2
    assert capsys.readouterr().err.strip() == f'error: {reason}'


def test_params_file_gives_the_tools_the_config_the_node_runs(ros, tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text(PARAMS_FILE)
    node = _node_from_file(ros, path)
    try:
        assert node.backend_name == 'sgbm' and node.backend.config == EXPECTED
    finally:
        node.destroy_node()
    options = process_bag.options_from_args(
        process_bag.build_parser().parse_args(['in.mcap', '--params-file', str(path)]))
    outputs = options.settings().outputs
    assert (options.backend, outputs.max_disparity) == ('sgbm', 48.0)
    assert make_backend(options).config == EXPECTED
    assert (outputs.min_disparity, outputs.stride, outputs.use_color, outputs.min_confidence) \
        == (8.0, 2, False, 0.25)  # the outputs' options are the node's too
    parse = process_bag.build_parser().parse_args
    assert process_bag.options_from_args(parse(['in.mcap', '--params-file', str(path), '--stride',
                                                '4'])).settings().outputs.stride == 4
    with pytest.raises(ConfigError, match=r'^point_cloud_stride: expected a value in \[1, 64\]'):
        process_bag.options_from_args(parse(['in.mcap', '--stride', '0']))
    backends, settings = evaluate.engine_settings(
        evaluate.build_parser().parse_args(['scenes', '--params-file', str(path)]))
    assert (backends, EngineConfig(**settings)) == (['sgbm'], EXPECTED)
    assert benchmark.engine_config(
        benchmark.build_parser().parse_args(['--params-file', str(path)])) == EXPECTED
    # -p after the file, a tool's own flags after -p; values typed as ros2 run types them
    args = evaluate.build_parser().parse_args(['s', '--params-file', str(path), '-p',
                                               'patch_batch:=1', '-p', 'initializer:=sgbm',
                                               '--patch-batch', '3'])
    assert evaluate.engine_settings(args)[1] == {**EXPECTED.settings(), 'patch_batch': 3,
                                                 'initializer': 'sgbm'}
    with pytest.raises(ConfigError, match=r"^patch_batch: expected an integer, got 'two'$"):
        benchmark.engine_config(benchmark.build_parser().parse_args(['-p', 'patch_batch:=two']))


REMOVED_RRU = (r'^parameter rru_iterations was removed: set phase1_iterations and '
               r'phase2_iterations instead')


def test_removed_rru_iterations_is_an_error_naming_the_two_parameters(ros, tmp_path):
    with pytest.raises(ConfigError, match=REMOVED_RRU):
        ros.start(backend='sgbm', max_disparity=32, rru_iterations=[3, 2])
    path = tmp_path / 'old.yaml'
    path.write_text('/**:\n  ros__parameters:\n    backend: sgbm\n    rru_iterations: [4, 6]\n')
    with pytest.raises(ConfigError, match=REMOVED_RRU):
        _node_from_file(ros, path)
    tool = REMOVED_RRU.replace('^parameter ', '^')
    with pytest.raises(ConfigError, match=tool):
        process_bag.options_from_args(
            process_bag.build_parser().parse_args(['in.mcap', '--params-file', str(path)]))
    with pytest.raises(ConfigError, match=tool):
        evaluate.engine_settings(
            evaluate.build_parser().parse_args(['s', '-p', 'rru_iterations:=[3]']))
