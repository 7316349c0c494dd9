"""config/orstereo.yaml and docs/NODE.md's parameter table, generated from the settings'
metadata (ros.params): `python -m orstereo_ros.ros.parameters.reference --yaml | --markdown`."""

from __future__ import annotations

import argparse
import json
import re
import sys
import textwrap
from typing import Any

from orstereo_ros.ros.parameters.table import PARAMS

YAML_HEADER = '''\
# Default parameters of the orstereo_ros stereo_node, generated from the settings' metadata
# (engine/config.py, ros/parameters/table.py):
# python -m orstereo_ros.ros.parameters.reference --yaml
# `/**` matches the node under any name and namespace. [live] = may be changed at runtime
# (`ros2 param set`), taking effect at the next frame; [static] = read at start-up.
/**:
  ros__parameters:
'''
YAML_FOOTER = '''\
    # QoS: subscriptions are SensorDataQoS, publishers reliable depth 10; override per topic:
    # qos_overrides./stereo/left/image_rect.subscription.reliability: reliable
'''


def _text(value: Any) -> str:
    """A default as YAML / the docs write it."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return value if re.fullmatch(r'[A-Za-z][\w.-]*', value) else json.dumps(value) \
            .replace('"', "'")
    return repr(value)


def yaml_text() -> str:
    """config/orstereo.yaml: every parameter with its default, description and limits."""
    lines = [YAML_HEADER.rstrip('\n')]
    for spec in PARAMS:
        tags = ', '.join(t for t in ('live' if spec.live else 'static',
                                     spec.limits().replace(', ', ' | ')) if t)
        lines += textwrap.wrap(f'[{tags}] {spec.description}', 96, initial_indent='    # ',
                               subsequent_indent='    #   ', break_on_hyphens=False)
        lines.append(f'    {spec.name}: {_text(spec.default)}')
    return '\n'.join(lines) + '\n' + YAML_FOOTER


def markdown_table() -> str:
    """docs/NODE.md's parameter table (name, default, range / choices, live, meaning)."""
    lines = ['| name | default | range / choices | live | meaning |', '|---|---|---|---|---|']
    for spec in PARAMS:
        meaning = re.sub(r'(<\w+>[\w/]*)', r'`\1`', spec.description)  # not HTML
        meaning = meaning.replace('|', '\\|')  # a cell of the table, not a column break
        lines.append(f'| `{spec.name}` | {_text(spec.default)} | {spec.limits()} | '
                     f'{"yes" if spec.live else "no"} | {meaning} |')
    return '\n'.join(lines) + '\n'


def main(argv: list[str] | None = None) -> int:
    """Print config/orstereo.yaml (--yaml) or docs/NODE.md's table (--markdown)."""
    parser = argparse.ArgumentParser(prog='python -m orstereo_ros.ros.parameters.reference',
                                     description=main.__doc__)
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument('--yaml', action='store_true', help='config/orstereo.yaml')
    what.add_argument('--markdown', action='store_true', help="docs/NODE.md's table")
    args = parser.parse_args(argv)
    sys.stdout.write(yaml_text() if args.yaml else markdown_table())
    return 0


if __name__ == '__main__':
    sys.exit(main())
