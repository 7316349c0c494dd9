"""package.xml declares what the code imports: every third-party top-level import of
orstereo_ros/ and launch/ has an exec_depend (or is a documented pip requirement), every
test import a dependency, and every test_depend is used by a test."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# import name -> rosdep key (rosdistro rosdep/python.yaml, base.yaml; ROS packages by name)
ROSDEP_KEYS = {
    'ament_index_python': 'ament_index_python',
    'builtin_interfaces': 'builtin_interfaces',
    'cv2': 'python3-opencv',
    'diagnostic_msgs': 'diagnostic_msgs',
    'launch': 'launch',
    'launch_ros': 'launch_ros',
    'lifecycle_msgs': 'lifecycle_msgs',
    'mcap_ros2': 'mcap-ros2-support',  # a pip key (python.yaml), as the next two
    'numpy': 'python3-numpy',
    'onnxruntime': 'python3-onnxruntime-pip',
    'pytest': 'python3-pytest',
    'rcl_interfaces': 'rcl_interfaces',
    'rclpy': 'rclpy',
    'rosgraph_msgs': 'rosgraph_msgs',
    'sensor_msgs': 'sensor_msgs',
    'simplejpeg': 'python3-simplejpeg-pip',
    'skimage': 'python3-skimage',
    'std_msgs': 'std_msgs',
    'stereo_msgs': 'stereo_msgs',
    'torch': 'python3-torch',
    'tqdm': 'python3-tqdm',
    'yaml': 'python3-yaml',
}
# import name -> PyPI name, for the imports without a rosdep key in rosdistro's python.yaml
# (package.xml comment, README)
PIP_ONLY = {
    'fsspec': 'fsspec',
    'mcap': 'mcap',
    'onnx': 'onnx',
    'onnxscript': 'onnxscript',
    'ray': 'ray',
    's3fs': 's3fs',
    'safetensors': 'safetensors',
}
FIRST_PARTY = {'orstereo_ros', 'test', 'benchmarks', 'experiments'}  # this repository's
# Imports that are only probed, inside a try, and never required (no dependency to declare)
PROBED = {'tensorrt': 'engine/feeds.py: the TensorRT version for the engine cache key'}


def top_level_imports(paths: Iterable[Path]) -> dict[str, set[str]]:
    """{top-level module: files importing it} for absolute imports, at any depth in the AST
    (function-level imports included), without the standard library and our own packages."""
    found: dict[str, set[str]] = {}
    for path in paths:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.partition('.')[0]
                if top not in sys.stdlib_module_names and top not in FIRST_PARTY:
                    found.setdefault(top, set()).add(str(path.relative_to(REPO)))
    return found


def declared(kind: str) -> set[str]:
    """The keys of package.xml's <kind> elements (<depend> counts for every kind)."""
    root = ET.parse(REPO / 'package.xml').getroot()
    return {e.text.strip() for e in root.findall(kind) + root.findall('depend')}


def _undeclared(imports: dict[str, set[str]], deps: set[str]) -> list[str]:
    return sorted(f'{name} (in {", ".join(sorted(files))}): '
                  + (f'rosdep key {ROSDEP_KEYS[name]} not declared' if name in ROSDEP_KEYS
                     else 'no dependency mapped: add its rosdep key or pip name to this test')
                  for name, files in imports.items()
                  if name not in PIP_ONLY and name not in PROBED
                  and ROSDEP_KEYS.get(name) not in deps)


def _package_sources() -> list[Path]:
    return sorted((REPO / 'orstereo_ros').rglob('*.py')) + sorted((REPO / 'launch').glob('*.py'))


def test_every_third_party_import_of_the_package_is_an_exec_depend():
    imports = top_level_imports(_package_sources())
    assert {'cv2', 'rclpy', 'torch', 'mcap'} <= set(imports)  # the walk sees the package
    assert _undeclared(imports, declared('exec_depend')) == []


def test_every_third_party_import_of_the_tests_is_a_dependency():
    imports = top_level_imports(sorted((REPO / 'test').rglob('*.py')))
    assert 'pytest' in imports
    deps = declared('exec_depend') | declared('test_depend')
    assert _undeclared(imports, deps) == []


def test_every_test_depend_is_used_by_a_test():
    used = {ROSDEP_KEYS.get(name) for name in top_level_imports(
        sorted((REPO / 'test').rglob('*.py')))}
    assert sorted(declared('test_depend') - used) == []


def test_no_dependency_is_declared_twice_or_without_an_import():
    root = ET.parse(REPO / 'package.xml').getroot()
    keys = [e.text.strip() for e in root if e.tag.endswith('depend')]
    assert len(keys) == len(set(keys)), keys
    imported = {ROSDEP_KEYS.get(name) for name in top_level_imports(_package_sources())}
    assert sorted(declared('exec_depend') - imported) == []


def test_the_keyless_imports_are_documented_as_pip_requirements():
    xml = (REPO / 'package.xml').read_text()
    readme = (REPO / 'README.md').read_text()
    assert 'rosdep install --from-paths src --ignore-src -r -y' in readme
    pip_lines = [line for line in readme.splitlines() if re.match(r'\s*pip3? install ', line)]
    for name, pypi in PIP_ONLY.items():
        assert pypi in xml, f'{pypi} ({name}) is not named in package.xml'
        assert any(pypi in line.split() for line in pip_lines), f'{pypi}: no pip line in README'


def test_package_xml_names_as_pip_requirements_only_the_keyless_imports():
    """Its comment's `pip install` line is PIP_ONLY, no more: an import with a rosdep key
    (mcap-ros2-support, python3-onnxruntime-pip, python3-simplejpeg-pip) is an exec_depend."""
    xml = (REPO / 'package.xml').read_text()
    pip = re.search(r'pip install ([^>]*?)-->', xml, re.S)
    assert pip is not None, 'no pip install line in package.xml'
    assert sorted(pip.group(1).split()) == sorted(PIP_ONLY.values())
