"""stereo_node parameters: one table of declarations (descriptors, ranges) and on-set checks.

Each `ParamSpec` names its default (the value `config/orstereo.yaml` also holds), a
description, a range or a set of choices, and whether a change at runtime takes effect at the
next frame (`live`) or needs a restart (`read_only`, as stereo_image_proc's sync options).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.node import Node

from orstereo_ros.errors import ConfigError

__all__ = ['BACKEND_CHOICES', 'DEVICE_CHOICES', 'DISPARITY_PARAMS', 'ENGINE_PARAMS', 'PARAMS',
           'SPECS', 'TRANSPORT_CHOICES', 'ParamSpec', 'check_change', 'check_engine_config',
           'declare_parameters', 'disparity_window', 'engine_changes', 'iterations',
           'plain_value']

BACKEND_CHOICES = ('orstereo', 'orstereo_phase1', 'sgbm')
DEVICE_CHOICES = ('auto', 'cpu', 'cuda')
PRECISION_CHOICES = ('fp32', 'fp16', 'bf16')
INITIALIZER_CHOICES = ('network', 'sgbm')
TRANSPORT_CHOICES = ('raw', 'compressed')
# The disparity window parameters: one rule (disparity_window) for all three.
DISPARITY_PARAMS = ('min_disparity', 'max_disparity', 'disparity_range')


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    Attributes:
        name, default, description: as declared (the type follows the default).
        low, high, step: numeric range (integer_range / floating_point_range); None = none.
        choices: allowed string values (checked on set; listed in additional_constraints).
        live: True = may change at runtime and takes effect at the next frame; False = read
            only after start-up (restart the node to change it).
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    step: float | None = None
    choices: tuple[str, ...] = ()
    live: bool = True

    def descriptor(self) -> ParameterDescriptor:
        """The rcl_interfaces ParameterDescriptor (ranges, read_only, constraints)."""
        desc = ParameterDescriptor(name=self.name, description=self.description,
                                   read_only=not self.live)
        desc.type = _param_type(self.default)
        if self.choices:
            desc.additional_constraints = f'one of {", ".join(self.choices)}'
        if self.low is not None and self.high is not None:
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                desc.integer_range = [IntegerRange(from_value=int(self.low),
                                                   to_value=int(self.high),
                                                   step=int(self.step or 1))]
            elif isinstance(self.default, float):
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(self.low), to_value=float(self.high),
                    step=float(self.step or 0.0))]
        return desc


def _param_type(value: Any) -> int:
    if isinstance(value, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(value, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(value, float):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(value, str):
        return ParameterType.PARAMETER_STRING
    if isinstance(value, (list, tuple)) and all(isinstance(v, int) for v in value):
        return ParameterType.PARAMETER_INTEGER_ARRAY
    raise TypeError(f'no parameter type for {value!r}')


_P = ParamSpec
PARAMS: tuple[ParamSpec, ...] = (
    # matcher (static: the backend is built once)
    _P('backend', 'orstereo', 'stereo matcher: orstereo (learned, two-phase), orstereo_phase1 '
       'or sgbm (OpenCV, no weights, no PyTorch); a learned backend that cannot be built (no '
       'PyTorch, weights that cannot be loaded) falls back to sgbm (reported on /diagnostics)',
       choices=BACKEND_CHOICES, live=False),
    _P('weights', '', 'safetensors checkpoint of the learned backends; empty = the shipped '
       'weights (orstereo_ros/weights/ in the installed package)', live=False),
    _P('device', 'auto', 'torch device: auto (cuda if available), cpu, cuda or cuda:N',
       live=False),
    _P('precision', 'fp32', 'inference precision on CUDA (CPU always runs fp32)',
       choices=PRECISION_CHOICES, live=False),
    # engine (live: applied between frames)
    _P('phase1_width', 1024, 'width of the phase-1 pass (px, multiple of 32); narrower '
       'inputs run phase 1 only', 64, 8192, 32),
    _P('patch_size', 512, 'phase-2 patch side (px, multiple of 32)', 64, 4096, 32),
    _P('patch_overlap', 32, 'overlap of neighbouring phase-2 patches (px, <= patch_size/2)',
       0, 2048),
    _P('rru_iterations', [4, 4], 'RRU iterations [phase 1, phase 2] (one value = both), '
       'each 1..64'),
    _P('patch_batch', 4, 'phase-2 patches per forward pass (bounds GPU memory; halved '
       'automatically on CUDA out-of-memory)', 1, 256),
    _P('initializer', 'sgbm', 'phase-1 initial disparity: sgbm (refined by RRU + NLR) or network '
       '(BDE + BME)',
       choices=INITIALIZER_CHOICES),
    _P('max_disparity', 256, 'disparity search range at full resolution (px); sgbm rounds '
       'it up to a multiple of 16; ignored when disparity_range > 0', 1, 4096),
    _P('min_disparity', 0, 'smallest valid disparity (px, stereo_image_proc); smaller ones '
       'are published invalid', 0, 4095),
    _P('disparity_range', 0, 'stereo_image_proc: search up to min_disparity + '
       'disparity_range (px) instead of max_disparity; 0 = use max_disparity', 0, 4096),
    # outputs (live)
    _P('occlusion_threshold', 0.5, 'occlusion probability above which a pixel is occluded '
       '(occlusion mask 255, and dropped from the cloud)', 0.0, 1.0),
    _P('publish_occlusion_probability', False, 'also publish occlusion_probability (32FC1)'),
    _P('min_confidence', 0.0, 'pixels whose confidence is below this are NaN in depth and '
       'left out of the cloud (the disparity keeps them); 0 = keep everything', 0.0, 1.0),
    _P('publish_disparity_color', False, 'also publish disparity/image_color (bgr8, '
       'colourised over the disparity window) for viewers without DisparityImage'),
    _P('publish_point_cloud', True, 'publish points2 (needs camera_info)'),
    _P('point_cloud_stride', 1, 'point cloud decimation in both directions', 1, 64),
    _P('point_cloud_organized', True, 'organized cloud (image grid, NaN where invalid); '
       'false: valid points only (height 1)'),
    _P('avoid_point_cloud_padding', False, '16/12 B per point instead of 32/16 B'),
    _P('use_color', True, 'add the rgb field from the left image'),
    _P('min_depth', 0.0, 'nearest cloud point kept (m)', 0.0, 1.0e4),
    _P('max_depth', 0.0, 'farthest cloud point kept (m); 0 = no limit', 0.0, 1.0e4),
    _P('point_cloud_drop_occluded', True, 'leave occluded pixels out of the cloud'),
    # behaviour
    _P('always_process', False, 'process every set even when nothing subscribes (bag runs); '
       'false = lazy: input subscriptions exist only while an output has a subscriber'),
    # synchronizer and camera_info (static, as stereo_image_proc)
    _P('queue_size', 5, 'synchronizer queue per input topic', 1, 100, live=False),
    _P('approximate_sync', False, 'match stamps approximately (within the tolerance) instead '
       'of exactly', live=False),
    _P('approximate_sync_tolerance_seconds', 0.0, 'approximate sync: largest stamp spread of '
       'a set (s); 0 = unbounded', 0.0, 10.0, live=False),
    _P('image_transport', 'raw', 'input transport, as stereo_image_proc: raw (Image on '
       '<side>/image_rect) or compressed (CompressedImage, jpeg / png, on '
       '<side>/image_rect/compressed)', choices=TRANSPORT_CHOICES, live=False),
    _P('use_system_default_qos', False, 'subscribe and publish with the system default QoS '
       'instead of SensorDataQoS / reliable depth 1 and the qos_overrides parameters',
       live=False),
    _P('cache_camera_info', True, 'true: synchronize the two images by stamp and use the '
       'latest camera_info of each side (works without camera_info: disparity and occlusion '
       'only); false: synchronize all four topics by stamp, as stereo_image_proc', live=False),
)
SPECS: dict[str, ParamSpec] = {p.name: p for p in PARAMS}

# Parameters that map onto StereoEngine.configure fields.
ENGINE_PARAMS = ('phase1_width', 'patch_size', 'patch_overlap', 'rru_iterations',
                 'patch_batch', 'initializer', 'max_disparity')


def declare_parameters(node: Node, overrides: Mapping[str, Any] | None = None
                       ) -> dict[str, Any]:
    """Declare every PARAMS entry on `node` (ros-args and YAML values win over the defaults;
    `overrides` are defaults for tests) and return {name: value}.

    Raises:
        ConfigError: a start-up value fails check_change (rclpy itself rejects values outside
            a descriptor range).
    """
    values = {}
    for spec in PARAMS:
        default = (overrides or {}).get(spec.name, spec.default)
        param = node.declare_parameter(spec.name, default, spec.descriptor())
        values[spec.name] = plain_value(param.value)
    for name, value in values.items():
        reason = check_change(name, value, values)
        if reason is not None and name != 'backend':  # an unknown backend falls back
            raise ConfigError(f'parameter {reason}')
    return values


def plain_value(value: Any) -> Any:
    """A parameter value as plain Python (rclpy returns integer arrays as array.array)."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        return value
    return list(value)


def iterations(value: Sequence[int]) -> tuple[int, int]:
    """rru_iterations -> (phase 1, phase 2)."""
    vals = [int(v) for v in value]
    return (vals[0], vals[0]) if len(vals) == 1 else (vals[0], vals[1])


def check_change(name: str, value: Any, current: Mapping[str, Any]) -> str | None:
    """Why `name := value` is invalid given the other `current` values; None if it is fine.

    Ranges are checked here too (rclpy checks descriptor ranges, but the message then names
    no reason a user can act on for choices or arrays).
    """
    spec = SPECS.get(name)
    if spec is None:
        return None
    value = plain_value(value)
    if spec.choices and value not in spec.choices:
        return f'{name}: expected one of {list(spec.choices)}, got {value!r}'
    if name == 'device' and not (value in DEVICE_CHOICES or str(value).startswith('cuda:')):
        return f'device: expected auto, cpu, cuda or cuda:N, got {value!r}'
    if spec.low is not None and not isinstance(value, bool) \
            and isinstance(value, (int, float)) and not spec.low <= value <= spec.high:
        return f'{name}: expected a value in [{spec.low}, {spec.high}], got {value}'
    if spec.step and isinstance(spec.default, int) and (value - spec.low) % spec.step:
        return f'{name}: expected a multiple of {int(spec.step)}, got {value}'
    if name == 'rru_iterations':
        if not 1 <= len(value) <= 2 or not all(1 <= int(v) <= 64 for v in value):
            return f'rru_iterations: expected 1 or 2 values in [1, 64], got {value}'
    merged = {**current, name: value}
    if name in ('patch_size', 'patch_overlap') and \
            merged['patch_overlap'] > merged['patch_size'] // 2:
        return (f'patch_overlap: expected <= patch_size/2 = {merged["patch_size"] // 2}, '
                f'got {merged["patch_overlap"]}')
    if name in DISPARITY_PARAMS and all(p in merged for p in DISPARITY_PARAMS):
        try:
            disparity_window(merged)
        except ConfigError as err:
            return str(err)
    if name in ('min_depth', 'max_depth') and merged['max_depth'] > 0 \
            and merged['max_depth'] <= merged['min_depth']:
        return (f'depth range: expected max_depth > min_depth (or 0 = no limit), got '
                f'min_depth {merged["min_depth"]}, max_depth {merged["max_depth"]}')
    return None


def disparity_window(values: Mapping[str, Any]) -> tuple[int, int]:
    """(min_disparity, upper end) of the search in raw px from the parameter values.

    The upper end is min_disparity + disparity_range when disparity_range > 0 (the names of
    stereo_image_proc), else max_disparity. It is the backend's max_disparity and the
    DisparityImage max_disparity (before the principal-point offset).

    Raises:
        ConfigError: the window is empty (upper end <= min_disparity) or ends above 4096.
    """
    low, span = int(values['min_disparity']), int(values['disparity_range'])
    high = low + span if span > 0 else int(values['max_disparity'])
    if high <= low or high > SPECS['max_disparity'].high:
        msg = (f'disparity range: expected min_disparity < upper end <= '
               f'{int(SPECS["max_disparity"].high)} (upper end = min_disparity + '
               f'disparity_range, or max_disparity when disparity_range is 0), got '
               f'min_disparity {low}, disparity_range {span}, max_disparity '
               f'{values["max_disparity"]}')
        raise ConfigError(msg)
    return low, high


def engine_changes(values: Mapping[str, Any]) -> dict[str, Any]:
    """EngineConfig field changes for the ENGINE_PARAMS among `values`."""
    out: dict[str, Any] = {}
    for name, value in values.items():
        if name == 'rru_iterations':
            out['phase1_iterations'], out['phase2_iterations'] = iterations(value)
        elif name in ENGINE_PARAMS:
            out[name] = value
    return out


def check_engine_config(config: Any, changes: Mapping[str, Any]) -> str | None:
    """Validate EngineConfig changes without applying them (its __post_init__ checks)."""
    try:
        replace(config, **changes)
    except (ValueError, TypeError) as err:
        return str(err)
    return None
